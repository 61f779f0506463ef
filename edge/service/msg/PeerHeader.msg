# The header of every message between daemons (edge.swarm): who sent it, its place in the sender's
# sequence and when it was sent. The message's tag (its last field) signs every byte before it.
uint64 seq          # per sender, strictly increasing: max(wall-clock microseconds, previous + 1)
int64 stamp_ns      # send time on the sender's clock (its core's t_ns)
uint16 sender_id    # the sender's vehicle id in the roster; the key expression names it too
uint8 version       # wire schema version (1)
uint8 kind          # what the message is: 1 state, 2 uav detections, 3 time sync, 4 claims, 5 targets (edge.swarm.messages)
