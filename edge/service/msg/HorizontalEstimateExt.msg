# What geometry_msgs/PoseWithCovarianceStamped on /edge/estimate/horizontal cannot carry:
# the velocity, the position-velocity cross covariance, and the health flag. Same header stamp.
std_msgs/Header header
float64[2] vel_ne_mps
float64[16] covariance   # row-major 4x4 over (n, e, vn, ve)
bool healthy
