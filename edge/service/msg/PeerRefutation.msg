# A target the sender refutes (edge.core.allocation.auction.Refutation), in its claims: its camera, or a
# peer's that it passes on, looked where the track is on max_misses frames in a row and fixed nothing.
uint64 track_id            # target-map track id (edge.core.estimation.targets), as in target_ids
float64 age_s              # the last such frame, this long before the claims were made (>= 0, finite)
