# The occupancy map (edge.mapping) at one moment, recorded every [mapping] snapshot_period_s and at the end
# of the flight (final = true). `ot` is the octree in OctoMap's .ot format, probabilities kept: write the
# bytes to a file and read it with edge.mapping.occupancy.OccupancyMap.read (or octomap's OcTree.read,
# octovis). The statistics are the map's at the same moment (edge.mapping.occupancy.MapStats) and what
# the feed turned away (edge.mapping.feed.FeedCounters); counts are cumulative over the flight.
std_msgs/Header header            # frame_id local_ned; z = -height above the take-off ground
uint8[] ot
bool final
uint64 memory_bytes               # the octree's memory (octomap's memoryUsage)
uint64 pool_bytes                 # the configured memory pool it must stay within
uint64 nodes
uint64 free_leaves
uint64 occupied_leaves
float64 known_volume_m3           # the volume of all leaves (what FUEL and FALCON plot)
uint64 inserted_batches
uint64 inserted_rays
uint64 refused_batches            # refused because the pool was full
uint64 compressions               # maximum-likelihood prunings to stay within the pool
bool pool_full
float64 cpu_s                     # the map thread's CPU time so far
uint64 batches_dropped            # batches the map thread's full queue dropped
uint64 rays_invalid               # NaN, infinite or negative ranges left out
uint64 depth_frames
uint64 depth_frames_dropped       # a frame of the wrong size for the configured camera
uint64 depth_pixels_invalid       # NaN, infinite or negative depths left out
