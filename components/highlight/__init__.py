"""The laser highlight stage: the cross-line on each registered defect (paper Fig. 2c)."""
