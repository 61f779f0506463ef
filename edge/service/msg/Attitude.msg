# The flight controller's attitude as Euler angles: a quaternion round trip would not give back
# the same floats, and replay must feed the core bit-identical inputs.
std_msgs/Header header
float64[3] euler_rad        # roll, pitch, yaw
float64[3] rates_body_rps   # body frame (forward, right, down)
