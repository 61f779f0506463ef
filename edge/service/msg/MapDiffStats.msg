# The map sharing's counters since the daemon started (edge.mapping.diffs.DiffExchange and the daemon's
# sends on the peer link, kind mapdiff), recorded about once a second and at the end, with [mapping]
# share_diffs and a [swarm].
std_msgs/Header header
uint64 diffs                 # diffs of this vehicle's map taken (one or more messages each)
uint64 messages_sent         # mapdiff messages the peer link sent
uint64 bytes_sent            # their wire bytes (signed CDR, before the middleware's framing)
uint64 cells_sent            # cells they carried
uint64 messages_unsent       # refused by the link, no link, or lost from the map thread's outbox
uint64 received              # peers' diffs that reached the map thread
uint64 applied               # of them fused into the map
uint64 cells_applied
float64 bytes_per_s          # bytes_sent over the time since the previous record
string[] drop_reasons        # why peers' diffs were dropped (edge.mapping.diffs.check_diff, "queue full")
uint64[] drop_counts         # one per reason
