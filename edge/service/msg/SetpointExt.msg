# What geometry_msgs/TwistStamped on /edge/output/setpoint cannot carry: which fields are set,
# the position and the yaw. Explicit flags, not NaN, so that a NaN setpoint (a bug) stays visible.
std_msgs/Header header
bool velocity_valid      # false: velocity masked out; the TwistStamped then holds NaN
bool position_valid
float64[3] pos_ned_m     # NaN when position_valid is false
bool yaw_valid
float64 yaw_rad          # NaN when yaw_valid is false
