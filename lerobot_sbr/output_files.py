"""Names of the files `lerobot-sbr retrieve` writes beside the output dataset (no heavy imports)."""

REPORT_NAME = "sbr_report.json"
ARRAYS_NAME = "sbr_frames.npz"
