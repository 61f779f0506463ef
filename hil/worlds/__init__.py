"""World files shipped with the bench (TOML), found through importlib.resources by hil.sim.world."""
