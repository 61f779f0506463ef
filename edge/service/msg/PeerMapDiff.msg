# A vehicle's map diff (edge.mapping.diffs), key .../<id>/mapdiff: the cells of the mission box whose label
# changed on the sender since its last diff, as runs of consecutive linear cell indices (C order over the
# box grid at the map's resolution, down fastest) that changed to the same label. The three run arrays
# are parallel; a diff too large for one message is split into several with the same diff_seq.
PeerHeader header
uint32 diff_seq            # per sender, increasing by one a diff
float32 resolution_m       # the grid's cell size (the map's resolution)
float32[3] grid_lo_ned_m   # the grid's corner (the mission box's minimum), local NED metres
uint16[3] shape            # cells along north, east, down
uint32[] run_starts        # linear index of each run's first cell
uint16[] run_lengths       # cells in each run (at least 1)
int8[] run_values          # 0 free, 1 occupied
uint8[6] tag
