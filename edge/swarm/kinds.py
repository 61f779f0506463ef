"""The kinds of message that travel between daemons: the name in the key expression, the code in the
header, and the ROS 2 message type. Imports nothing, so the flight log's codec can name the same table.

A later issue adds a kind here (a new code, never reusing one) with its `.msg` in `edge/service/msg`
(starting with `PeerHeader header`, ending with `uint8[6] tag`) and its codec in `edge.swarm.messages`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Final


@dataclass(frozen=True, slots=True)
class KindSpec:
    code: int
    msgtype: str


STATE: Final = "state"
UAV: Final = "uav"
TIMESYNC: Final = "timesync"
CLAIMS: Final = "claims"
TARGETS: Final = "targets"
MAPDIFF: Final = "mapdiff"

KINDS: Final[Mapping[str, KindSpec]] = {
    STATE: KindSpec(1, "edge_msgs/msg/PeerVehicleState"),
    UAV: KindSpec(2, "edge_msgs/msg/PeerUavDetections"),
    TIMESYNC: KindSpec(3, "edge_msgs/msg/PeerTimeSync"),
    CLAIMS: KindSpec(4, "edge_msgs/msg/PeerClaims"),
    TARGETS: KindSpec(5, "edge_msgs/msg/PeerTargetObservations"),
    MAPDIFF: KindSpec(6, "edge_msgs/msg/PeerMapDiff"),
}
KIND_BY_CODE: Final[Mapping[int, str]] = {spec.code: name for name, spec in KINDS.items()}
