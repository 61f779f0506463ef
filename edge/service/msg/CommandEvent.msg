# A command the core asked for (SENT) or the flight controller's answer to it (ACK).
uint8 SENT=0
uint8 ACK=1
std_msgs/Header header
uint8 event
string kind              # arm, disarm, set_mode, takeoff, land
float64 value            # takeoff altitude (m) or mode number
int64 command_t_ns       # stamp of the command this event is about (the header stamp for SENT)
int32 result             # MAV_RESULT for ACK, -1 for SENT
string result_name       # e.g. MAV_RESULT_ACCEPTED; empty for SENT
