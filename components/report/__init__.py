"""The inspection report of a run: report.json (the schema of the scene's truth file), report.html."""
