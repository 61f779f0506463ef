"""Transports between the daemon and the flight controller: MAVLink (UDP/TCP/serial), CAN, in-memory."""
