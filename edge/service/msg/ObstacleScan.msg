# Horizontal ranges (OBSTACLE_DISTANCE). Not sensor_msgs/LaserScan: that one needs evenly spaced
# angles and float32 ranges. Angles in the body frame, clockwise from forward.
std_msgs/Header header
float64[] angles_rad
float64[] distances_m    # NaN: no reading at that angle
float64 max_m
