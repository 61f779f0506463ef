# The flight controller's mode and arming state as the daemon saw them change.
std_msgs/Header header
string mode_name
bool armed
