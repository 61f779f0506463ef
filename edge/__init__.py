"""edge: the companion-computer daemon that flies (MAVLink/CAN links, estimation, mission, safety)."""
