"""Zenoh nodes of the kust swarm (coordinator, screener, expander, shooter, recorder) and their common runtime."""
