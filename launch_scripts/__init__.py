"""Start a local kust swarm as processes; configs for local runs."""
