"""The bench's exception hierarchy: every message names the bad value and where it came from."""

from __future__ import annotations


class HilError(Exception):
    """Base class for errors the bench reports to its user."""


class ConfigError(HilError):
    """A file or argument the user gave is wrong (bad key, bad value, missing file)."""


class WorldError(ConfigError):
    """A world file is wrong."""


class ParamFileError(ConfigError):
    """A parameter (.parm) file is wrong."""


class SimulationError(HilError):
    """The simulation cannot go on (JSBSim failed to load or step)."""
