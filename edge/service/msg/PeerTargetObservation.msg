# One geolocated target detection (edge.core.types.GeoObservation): where the sender put it and how sure.
int64 t_ns                 # capture time on the sender's clock
uint32 seq                 # the sender's own count of its target observations: (sender, seq) names it
uint64 track_id            # the sender's target-map track it went to (0: none)
float32[3] pos_ned_m       # the swarm's shared NED frame
uint16[6] cov_m2_f16       # upper triangle (xx, xy, xz, yy, yz, zz) as binary16, as PeerVehicleState
float32 confidence         # the detector's, 0..1
