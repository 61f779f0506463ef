"""Log replay: recorded flights through the current core (bit-exact, thresholds); real logs imported."""
