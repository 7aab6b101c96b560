"""Flight logs: one folder per run (docs/logs.md), written by a bus subscriber, read back by
``open_run``, replayed through vision and estimation, plotted and exported to MCAP."""
