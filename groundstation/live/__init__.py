"""Live views of a running flight, fed from the telemetry bus (nothing flows back)."""
