"""A run of the experiment: its configuration, the timed control loop, the safety supervisor, the
real-time settings, the run log (MCAP), telemetry, and the supervision of the run's processes."""
