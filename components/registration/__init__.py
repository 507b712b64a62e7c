"""The registrar: ICP common-source fusion, Cluster ICP to the site model, the world-locked defect map."""
