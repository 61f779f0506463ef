"""hil: the hardware-in-the-loop bench (JSBSim virtual autopilots, sensors, worlds, scenarios)."""
