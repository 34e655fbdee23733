"""What a run leaves on disk: history CSVs, the summary JSON, checkpoints, and the run guard."""
