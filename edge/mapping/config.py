"""The map's settings: the daemon's `[mapping]` section (parsed and checked by `edge.service.config`).

    [mapping]
    enabled = true
    resolution_m = 0.2                    # the octree's leaf size, m
    pool_mb = 32.0                        # the memory pool the octree must stay within, MiB
    box_min_ned_m = [-20.0, -20.0, -6.0]  # the mission box, local NED m (z down: min z is the top)
    box_max_ned_m = [20.0, 20.0, 0.0]
    view_period_s = 1.0                   # how often the core gets a new MapView (frontiers, labels)
    snapshot_period_s = 10.0              # how often the flight log gets the map as .ot bytes
    map_file = "map.ot"                   # written (atomically) at the end of the flight; absent: not
    prior_map_file = "prior.ot"           # optional: a map to start from (checked at load)
    share_diffs = true                    # with a [swarm]: send the map's diffs to the peers, fuse theirs
    diff_period_s = 1.0                   # how often this vehicle's diff goes out on the peer link
    diff_refresh_bytes_per_s = 5000.0     # the refresh of its announced labels on the wire (0: none), B/s

    [mapping.depth]                       # optional: the depth camera's intrinsics and mount
    width_px = 64
    height_px = 48
    hfov_deg = 87.0
    vfov_deg = 58.0
    max_m = 8.0
    pitch_down_deg = 0.0
    stride_px = 1
    url = "http://127.0.0.1:8091/depth"   # optional: the depth stream (16-bit PNG parts over HTTP)

Map sharing (`edge.mapping.diffs`) needs a `[swarm]` section too: without one `share_diffs` does nothing.
Every `diff_period_s` the map thread takes the cells whose label its own scans changed and the daemon sends
them as signed `mapdiff` messages (at most `MAX_RUNS_PER_MESSAGE` runs each); the roster peers' diffs are
fused into the map in the map thread. The peers must use the same box and resolution (a diff of another
grid is dropped and counted as "grid mismatch"). A diff lost on the link is made good by the refresh: every
`diff_period_s` one more message re-sends the next slice of the labels this vehicle announced, within
`diff_refresh_bytes_per_s` on the wire (`edge.mapping.diffs`, "Lost diffs"); a peer fuses only the cells
it had not heard of. The budget must buy at least one run a period (72 B a message, 7 B a run).

The map's frame is the core's local NED with z = -height above the take-off ground (what the missions
fly on), so the box's z is minus the heights it spans.
"""

from __future__ import annotations

import math
import urllib.parse
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Final

from edge.mapping.diffs import REFRESH_BYTES_PER_S
from edge.mapping.occupancy import MapConfig, MissionBox
from edge.mapping.scans import DepthCamera
from edge.service.validation import Rule, between, positive

MIB: Final = 1024 * 1024


@dataclass(frozen=True, slots=True)
class DepthCameraConfig:
    """`[mapping.depth]`: a pinhole depth camera on the body (see `edge.mapping.scans.DepthCamera`)."""

    width_px: int = 64
    height_px: int = 48
    hfov_deg: float = 87.0
    vfov_deg: float = 58.0
    max_m: float = 8.0
    pitch_down_deg: float = 0.0
    stride_px: int = 1
    url: str = ""
    """The camera's depth stream (`edge.mapping.depth_stream`: http://HOST:PORT/depth, 16-bit PNG parts);
    empty: the daemon reads none (a depth source handed to it, or no depth)."""

    def camera(self) -> DepthCamera:
        return DepthCamera(
            width_px=self.width_px,
            height_px=self.height_px,
            hfov_rad=math.radians(self.hfov_deg),
            vfov_rad=math.radians(self.vfov_deg),
            max_m=self.max_m,
            pitch_down_rad=math.radians(self.pitch_down_deg),
            stride_px=self.stride_px,
        )


@dataclass(frozen=True, slots=True)
class MappingConfig:
    """`[mapping]`: the occupancy map the daemon builds off the control path."""

    box_min_ned_m: tuple[float, float, float]
    box_max_ned_m: tuple[float, float, float]
    enabled: bool = True
    resolution_m: float = 0.2
    pool_mb: float = 32.0
    view_period_s: float = 1.0
    snapshot_period_s: float = 10.0
    map_file: Path | None = None
    prior_map_file: Path | None = None
    queue_size: int = 32
    """Batches waiting for the map thread; a full queue drops its oldest (counted)."""
    depth: DepthCameraConfig | None = None
    """Absent: no depth camera; depth frames handed to the map are dropped and counted."""
    share_diffs: bool = True
    """With a `[swarm]`: this map's diffs go to the peers and theirs are fused into it."""
    diff_period_s: float = 1.0
    """How often the map's diff is taken and sent (seconds)."""
    diff_refresh_bytes_per_s: float = REFRESH_BYTES_PER_S
    """The refresh's budget on the wire (B/s; 0: no refresh): lost diffs reach the peers again."""

    @property
    def pool_bytes(self) -> int:
        return int(self.pool_mb * MIB)

    @property
    def box(self) -> MissionBox:
        return MissionBox(self.box_min_ned_m, self.box_max_ned_m)

    def map_config(self) -> MapConfig:
        """The octree's settings (MapError when the box or the pool is wrong)."""
        return MapConfig(box=self.box, resolution_m=self.resolution_m, pool_bytes=self.pool_bytes)


def _depth_url(v: str) -> str | None:
    parts = urllib.parse.urlsplit(v)
    try:
        port = parts.port
    except ValueError:
        port = None
    if v == "" or (parts.scheme == "http" and parts.hostname and port is not None):
        return None
    return "an http://HOST:PORT/PATH URL of a depth stream, or empty"


#: Value checks by field (the box and the pool are checked against each other by `MapConfig`).
MAPPING_RULES: Final[Mapping[str, Rule]] = {
    "resolution_m": between(0.02, 5.0),
    "pool_mb": positive,
    "view_period_s": between(0.05, 60.0),
    "snapshot_period_s": between(0.5, 3600.0),
    "queue_size": between(1, 10_000),
    "diff_period_s": between(0.05, 60.0),
    "diff_refresh_bytes_per_s": between(0.0, 1_000_000.0),
}
DEPTH_RULES: Final[Mapping[str, Rule]] = {
    "width_px": between(1, 4096),
    "height_px": between(1, 4096),
    "hfov_deg": between(1.0, 179.0),
    "vfov_deg": between(1.0, 179.0),
    "max_m": between(0.1, 100.0),
    "pitch_down_deg": between(-90.0, 90.0),
    "stride_px": between(1, 64),
    "url": _depth_url,
}
