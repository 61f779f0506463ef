# Where a detection lies from the vehicle, body frame forward-right-down: bearing clockwise from
# forward, elevation above the body's horizontal plane, range from the box size and the class's known size.
int64 t_ns               # capture time of the frame, on the core's clock
string class_name
float64 confidence
float64 bearing_rad
float64 elevation_rad
float64 range_m          # NaN: unknown (box cut by the image edge, or no known size)
float64 range_sigma_m    # NaN when range_m is
