"""The inspection report of a run: report.json (the schema of ground_truth.json), report.html."""
