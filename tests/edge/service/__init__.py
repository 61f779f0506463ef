"""Tests of edge.service: the flight recorder, flight-log recovery and the tlog."""

import os

# pymavlink's mavutil picks MAVLink 1 unless this is set before its first import.
os.environ.setdefault("MAVLINK20", "1")
