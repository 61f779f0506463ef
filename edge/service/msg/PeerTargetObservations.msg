# The sender's geolocated target detections since its last such message (key .../<id>/targets).
PeerHeader header
PeerTargetObservation[] observations
uint8[6] tag
