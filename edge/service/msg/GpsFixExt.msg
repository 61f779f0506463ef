# The fields of a GpsFix that sensor_msgs/NavSatFix on /edge/input/gps cannot carry exactly.
# Written right after that NavSatFix with the same header stamp.
std_msgs/Header header
uint8 fix_type           # MAVLink GPS_FIX_TYPE as received (NavSatStatus has four states only)
int32 satellites
float64 eph_m            # NaN: the sender said "unknown"
float64 epv_m            # NaN: unknown
bool has_velocity
float64[3] vel_ned_mps   # NaN when has_velocity is false
