# The detector's result as the core received it (header stamp: the core's t_ns), with its health.
# Recorded when a new frame was processed or the health changed; an unhealthy one has no detections.
std_msgs/Header header
int64 frame_t_ns         # capture time of the frame the detections come from; 0 before the first
bool healthy
string status            # ok, starting, camera_disconnected, camera_stalled, bad_frames, detector_error, stopped
string detail            # why it is not ok
VisionDetection[] detections
TargetObservation[] observations   # one per detection, in the same order
