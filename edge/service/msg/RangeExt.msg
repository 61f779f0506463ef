# The exact RangeReading: sensor_msgs/Range on /edge/input/range holds float32 and has no source
# or signal quality, so replay reads this one. Same header stamp as that Range.
std_msgs/Header header
float64 distance_m       # NaN: no valid reading
float64 min_m
float64 max_m
string source            # "mavlink" or "dronecan"
uint8 signal_quality     # 0 unknown, 1..100
