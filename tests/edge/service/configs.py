"""Config texts the daemon's config tests (and replay's) start from, written once."""

from __future__ import annotations

LINK_ORIGIN = """\
[link]
url = "udpin://0.0.0.0:14540"

[origin]
lat_deg = 44.725801
lon_deg = -93.075866
alt_msl_m = 285.2111
"""

LOG = """
[log]
directory = "flights"
"""

# The smallest valid config: link, origin, the fixed-point landing with its defaults, a log directory.
MINIMAL = (
    LINK_ORIGIN
    + """
[mission]
kind = "fixed_point_landing"
"""
    + LOG
)
