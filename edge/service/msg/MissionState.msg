# The mission layer's phase (takeoff, navigate, land, ...) and a free-text detail.
std_msgs/Header header
string phase
string detail
