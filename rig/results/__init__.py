"""What a run leaves: metrics, the report, thesis-style figures and exports (CSV, Parquet,
``control.dat``)."""
