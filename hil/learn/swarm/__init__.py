"""Swarm navigation learning: the multi-agent environment, peer encodings, MAPPO, untrained references."""
