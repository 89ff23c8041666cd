"""The comparison report's stage: tables, figures and Rerun recordings made from ``evaluate``
results (a pipeline stage: it depends on teleop_data and conversions, never the reverse)."""
