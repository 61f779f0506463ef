"""The daemon's service layer around the pure core: flight recorder, MAVLink tlog, drivers' plumbing."""
