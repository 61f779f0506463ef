"""The occupancy map (OctoMap) built from the range sensors and the depth camera, off the control path.

`occupancy` holds the octree and its memory pool, `scans` turns sensor readings into batches, `frontiers`
finds and orders what is left to explore, `builder` runs it all and hands the core a `MapView`.
"""
