"""The navigation policy at the edge: the observation/action conversion, the runtime and the mission."""
