# The altitude Kalman filter's state: height above the home ground and climb rate (up positive),
# and the GPS altitude bias, with the full 3x3 covariance.
std_msgs/Header header
float64 height_m
float64 climb_mps
float64 gps_bias_m
float64[9] covariance    # row-major over (height_m, climb_mps, gps_bias_m)
bool healthy
bool range_used          # the last update included an accepted rangefinder reading
