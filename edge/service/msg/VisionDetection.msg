# One detected object in one camera frame: the box (x1, y1, x2, y2) in the frame's pixels.
int64 t_ns               # capture time of the frame, on the core's clock
string class_name
float64 confidence
float64[4] box_xyxy_px
