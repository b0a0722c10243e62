"""Message definitions of the kust swarm: one definition per type gives its msgpack codec, validated decoding, JSON schema and key expression."""
