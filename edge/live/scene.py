"""What the live view shows, as Foxglove's well-known messages: pure conversions, no server, no I/O.

Frames. Foxglove's 3D panel is z-up, so everything is published in one frame `map`: east, north, up (ENU)
about the core's local NED origin (the bench's world origin, which every core of a run shares), x = east,
y = north, z = up; vehicle `uav<id>` is a child frame of `map` (forward, left, up body axes). Every
position and covariance of the core (NED) is turned with P = [[0,1,0],[1,0,0],[0,0,-1]] (p_enu = P p_ned,
C_enu = P C_ned P), an attitude (ZYX Euler of the body's forward-right-down axes in NED) with
R_enu_flu = P R_ned_frd diag(1, -1, -1).

A peer track is drawn as its position ellipsoid at `TRACK_SIGMA_K` sigma (the eigen-decomposition of its
position covariance: the axes and their lengths, 2 k sqrt(eigenvalue) across), in the colour of the peer
it tracks, with a label (peer id, sigma = sqrt(trace), age of its last input); the entity's metadata
holds the full covariance (`cov_ned_m2`, row-major, NED, m^2) and what fed the track. Its exact numbers
also go out as JSON (`TRACKS_SCHEMA`) for Foxglove's plot and raw-message panels, as does each
`SeparationReport` (`SEPARATION_SCHEMA`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Final

import numpy as np
import numpy.typing as npt
from foxglove.messages import (
    ArrowPrimitive,
    Color,
    FrameTransform,
    KeyValuePair,
    Pose,
    PoseInFrame,
    Quaternion,
    SceneEntity,
    SpherePrimitive,
    TextPrimitive,
    Timestamp,
    Vector3,
)

from edge.core.estimation.peers import PeerTrack
from edge.core.separation import SeparationReport
from edge.core.types import Cov3

FloatArray = npt.NDArray[np.float64]

MAP_FRAME: Final = "map"
TRACK_SIGMA_K: Final = 2.0
"""Track ellipsoids are drawn at this many sigma (a 3-D Gaussian: 74 % of its mass inside at 2)."""
VEHICLE_DIAMETER_M: Final = 0.45
"""The F450's motor-to-motor diagonal, the sphere a vehicle is drawn as."""
NS: Final = 1_000_000_000

_P: Final = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
_FRD_TO_FLU: Final = np.diag([1.0, -1.0, -1.0])
# One colour per vehicle id (Okabe-Ito, distinguishable for colour-blind viewers).
_PALETTE: Final = (
    (0.90, 0.62, 0.00),
    (0.34, 0.71, 0.91),
    (0.00, 0.62, 0.45),
    (0.94, 0.89, 0.26),
    (0.00, 0.45, 0.70),
    (0.84, 0.37, 0.00),
    (0.80, 0.47, 0.65),
    (0.60, 0.60, 0.60),
)


def vehicle_frame(vehicle_id: int) -> str:
    return f"uav{vehicle_id}"


def timestamp(t_ns: int) -> Timestamp:
    """A Foxglove time stamp from a clock reading in ns (sim time on the bench, CLOCK_MONOTONIC live)."""
    t = max(int(t_ns), 0)
    return Timestamp(t // NS, t % NS)


def color(vehicle_id: int, alpha: float = 1.0) -> Color:
    r, g, b = _PALETTE[(vehicle_id - 1) % len(_PALETTE)]
    return Color(r=r, g=g, b=b, a=alpha)


def enu(p_ned: Sequence[float]) -> Vector3:
    """A NED vector as the ENU vector Foxglove draws (x east, y north, z up)."""
    return Vector3(x=float(p_ned[1]), y=float(p_ned[0]), z=-float(p_ned[2]))


def _rot_ned_frd(euler_rad: Sequence[float]) -> FloatArray:
    """Body (forward, right, down) to NED of ZYX Euler angles (roll, pitch, yaw)."""
    r, p, y = (float(a) for a in euler_rad)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def quaternion(m: FloatArray) -> Quaternion:
    """The unit quaternion of a rotation matrix (Shepperd's method: the largest diagonal term first)."""
    tr = float(m[0, 0] + m[1, 1] + m[2, 2])
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        w, x, y, z = 0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        w, x, y, z = (m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        w, x, y, z = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        w, x, y, z = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s
    return Quaternion(x=float(x), y=float(y), z=float(z), w=float(w))


def attitude_enu(euler_rad: Sequence[float] | None) -> Quaternion:
    """The body's (forward, left, up) orientation in `map` of a NED attitude; identity when unknown."""
    if euler_rad is None or not all(math.isfinite(a) for a in euler_rad):
        return Quaternion(w=1.0)
    return quaternion(_P @ _rot_ned_frd(euler_rad) @ _FRD_TO_FLU)


def pose(pos_ned_m: Sequence[float], euler_rad: Sequence[float] | None) -> Pose:
    return Pose(position=enu(pos_ned_m), orientation=attitude_enu(euler_rad))


def pose_in_frame(t_ns: int, pos_ned_m: Sequence[float], euler_rad: Sequence[float] | None) -> PoseInFrame:
    return PoseInFrame(timestamp=timestamp(t_ns), frame_id=MAP_FRAME, pose=pose(pos_ned_m, euler_rad))


def transform(
    t_ns: int, vehicle_id: int, pos_ned_m: Sequence[float], euler_rad: Sequence[float] | None
) -> FrameTransform:
    """`map` -> `uav<id>`: where the vehicle's body frame is."""
    return FrameTransform(
        timestamp=timestamp(t_ns),
        parent_frame_id=MAP_FRAME,
        child_frame_id=vehicle_frame(vehicle_id),
        translation=enu(pos_ned_m),
        rotation=attitude_enu(euler_rad),
    )


def finite(v: Sequence[float]) -> bool:
    return all(math.isfinite(x) for x in v)


def vehicle_entity(
    t_ns: int,
    vehicle_id: int,
    pos_ned_m: Sequence[float],
    euler_rad: Sequence[float] | None,
    label: str,
    *,
    entity_id: str | None = None,
    alpha: float = 1.0,
) -> SceneEntity:
    """A vehicle as a sphere of its size with a heading arrow and its label, in `map`."""
    p = pose(pos_ned_m, euler_rad)
    above = Pose(position=enu((pos_ned_m[0], pos_ned_m[1], pos_ned_m[2] - 0.5)), orientation=Quaternion(w=1))
    d = VEHICLE_DIAMETER_M
    return SceneEntity(
        timestamp=timestamp(t_ns),
        frame_id=MAP_FRAME,
        id=entity_id or vehicle_frame(vehicle_id),
        spheres=[SpherePrimitive(pose=p, size=Vector3(x=d, y=d, z=0.3 * d), color=color(vehicle_id, alpha))],
        arrows=[
            ArrowPrimitive(
                pose=p,
                shaft_length=0.4,
                shaft_diameter=0.04,
                head_length=0.15,
                head_diameter=0.1,
                color=color(vehicle_id, alpha),
            )
        ],
        texts=[TextPrimitive(pose=above, billboard=True, font_size=14.0, scale_invariant=True, text=label)],
    )


def ellipsoids(
    positions_ned_m: Sequence[Sequence[float]], covs_ned_m2: Sequence[Cov3], k: float = TRACK_SIGMA_K
) -> list[tuple[Pose, Vector3]]:
    """The k-sigma ellipsoids of NED position covariances, as SpherePrimitive poses and sizes in `map`:
    the eigenvectors (a right-handed frame) are the axes, 2 k sqrt(eigenvalue) the diameters. One batched
    eigen-decomposition for all of them (numpy's per-call overhead is most of the cost of a 3x3); a
    covariance that is not finite gives a point at the position."""
    if not positions_ned_m:
        return []
    c = _P @ np.array(covs_ned_m2, dtype=np.float64).reshape(-1, 3, 3) @ _P
    c = 0.5 * (c + np.swapaxes(c, 1, 2))
    ok = np.all(np.isfinite(c), axis=(1, 2))
    c[~ok] = np.eye(3)
    values, vectors = np.linalg.eigh(c)
    flip = np.linalg.det(vectors) < 0
    vectors[flip, :, 2] = -vectors[flip, :, 2]
    sizes = 2.0 * k * np.sqrt(np.clip(values, 0.0, None))
    out = []
    for i, pos in enumerate(positions_ned_m):
        if ok[i]:
            s = sizes[i]
            out.append(
                (
                    Pose(position=enu(pos), orientation=quaternion(vectors[i])),
                    Vector3(x=float(s[0]), y=float(s[1]), z=float(s[2])),
                )
            )
        else:
            out.append((Pose(position=enu(pos), orientation=Quaternion(w=1.0)), Vector3(x=0.0, y=0.0, z=0.0)))
    return out


def ellipsoid(pos_ned_m: Sequence[float], cov_ned_m2: Cov3, k: float = TRACK_SIGMA_K) -> tuple[Pose, Vector3]:
    """One `ellipsoids`."""
    return ellipsoids([pos_ned_m], [cov_ned_m2], k)[0]


def sources(track: PeerTrack) -> str:
    """What has fed the track ("broadcast+range+vision")."""
    names = [
        name
        for name, t in (
            ("broadcast", track.last_broadcast_t_ns),
            ("range", track.last_range_t_ns),
            ("vision", track.last_vision_t_ns),
        )
        if t is not None
    ]
    return "+".join(names) or "none"


def track_entities(t_ns: int, owner_id: int, tracks: Sequence[PeerTrack]) -> list[SceneEntity]:
    """Vehicle `owner_id`'s core's peer tracks, an entity each (`track_entity`)."""
    shapes = ellipsoids([t.pos_ned_m for t in tracks], [t.pos_cov_m2 for t in tracks])
    return [track_entity(t_ns, owner_id, t, shape) for t, shape in zip(tracks, shapes, strict=True)]


def track_entity(
    t_ns: int, owner_id: int, track: PeerTrack, shape: tuple[Pose, Vector3] | None = None
) -> SceneEntity:
    """A peer track of vehicle `owner_id`'s core: its ellipsoid (`shape`, computed when not given), label
    and covariance (module docstring)."""
    p, size = shape if shape is not None else ellipsoid(track.pos_ned_m, track.pos_cov_m2)
    cov = ",".join(f"{x:.6g}" for row in track.pos_cov_m2 for x in row)
    label = f"uav{track.peer_id} by uav{owner_id}: sigma {track.pos_sigma_m:.2f} m, age {track.age_s:.1f} s"
    above = Pose(
        position=enu((track.pos_ned_m[0], track.pos_ned_m[1], track.pos_ned_m[2] - 0.8)),
        orientation=Quaternion(w=1.0),
    )
    return SceneEntity(
        timestamp=timestamp(t_ns),
        frame_id=MAP_FRAME,
        id=track_entity_id(owner_id, track.peer_id),
        metadata=[
            KeyValuePair(key="peer_id", value=str(track.peer_id)),
            KeyValuePair(key="cov_ned_m2", value=cov),
            KeyValuePair(key="sources", value=sources(track)),
            KeyValuePair(key="age_s", value=f"{track.age_s:.3f}"),
        ],
        spheres=[SpherePrimitive(pose=p, size=size, color=color(track.peer_id, 0.35))],
        texts=[TextPrimitive(pose=above, billboard=True, font_size=11.0, scale_invariant=True, text=label)],
    )


def track_entity_id(owner_id: int, peer_id: int) -> str:
    return f"uav{owner_id}/track/uav{peer_id}"


def _num(x: float) -> float | None:
    """JSON has no inf or NaN: null."""
    return float(x) if math.isfinite(x) else None


def _vec(v: Sequence[float]) -> list[float | None]:
    return [_num(x) for x in v]


def track_json(track: PeerTrack) -> dict[str, Any]:
    return {
        "peer_id": track.peer_id,
        "pos_ned_m": _vec(track.pos_ned_m),
        "vel_ned_mps": _vec(track.vel_ned_mps),
        "pos_cov_m2": [_vec(r) for r in track.pos_cov_m2],
        "vel_cov_m2s2": [_vec(r) for r in track.vel_cov_m2s2],
        "pos_sigma_m": _num(track.pos_sigma_m),
        "age_s": _num(track.age_s),
        "range_bias_m": _num(track.range_bias_m),
        "sources": sources(track),
    }


def tracks_json(t_ns: int, owner_id: int, tracks: Sequence[PeerTrack]) -> dict[str, Any]:
    return {"t_ns": int(t_ns), "vehicle_id": owner_id, "tracks": [track_json(t) for t in tracks]}


def separation_json(owner_id: int, r: SeparationReport) -> dict[str, Any]:
    return {
        "t_ns": int(r.t_ns),
        "vehicle_id": owner_id,
        "changed": r.changed,
        "desired_ned_mps": _vec(r.desired_ned_mps),
        "filtered_ned_mps": _vec(r.filtered_ned_mps),
        "binding_peer": r.binding_peer,
        "closest_peer": r.closest_peer,
        "closest_margin_m": _num(r.closest_margin_m),
        "feasible": r.feasible,
        "peers": r.peers,
        "lost_peers": list(r.lost_peers),
        "reason": r.describe() if r.changed else "",
    }


def _obj(title: str, props: dict[str, Any]) -> dict[str, Any]:
    return {"title": title, "type": "object", "properties": props}


_VEC3: Final = {"type": "array", "items": {"type": ["number", "null"]}, "minItems": 3, "maxItems": 3}
_MAT3: Final = {"type": "array", "items": _VEC3, "minItems": 3, "maxItems": 3}
_NUM: Final = {"type": ["number", "null"]}
_INT_OR_NULL: Final = {"type": ["integer", "null"]}

TRACKS_SCHEMA: Final = _obj(
    "edge.live.PeerTracks",
    {
        "t_ns": {"type": "integer"},
        "vehicle_id": {"type": "integer"},
        "tracks": {
            "type": "array",
            "items": _obj(
                "edge.live.PeerTrack",
                {
                    "peer_id": {"type": "integer"},
                    "pos_ned_m": _VEC3,
                    "vel_ned_mps": _VEC3,
                    "pos_cov_m2": _MAT3,
                    "vel_cov_m2s2": _MAT3,
                    "pos_sigma_m": _NUM,
                    "age_s": _NUM,
                    "range_bias_m": _NUM,
                    "sources": {"type": "string"},
                },
            ),
        },
    },
)
"""JSON schema of a core's peer tracks (NED, metres, seconds; null where a value is not finite)."""

SEPARATION_SCHEMA: Final = _obj(
    "edge.live.Separation",
    {
        "t_ns": {"type": "integer"},
        "vehicle_id": {"type": "integer"},
        "changed": {"type": "boolean"},
        "desired_ned_mps": _VEC3,
        "filtered_ned_mps": _VEC3,
        "binding_peer": _INT_OR_NULL,
        "closest_peer": _INT_OR_NULL,
        "closest_margin_m": _NUM,
        "feasible": {"type": "boolean"},
        "peers": {"type": "integer"},
        "lost_peers": {"type": "array", "items": {"type": "integer"}},
        "reason": {"type": "string"},
    },
)
"""JSON schema of one `SeparationReport`: what the separation filter did to a velocity setpoint."""

PROXIMITY_SCHEMA: Final = _obj(
    "edge.live.Proximity",
    {
        "t_ns": {"type": "integer"},
        "min_distance_m": _NUM,
        "pair": {"type": "array", "items": {"type": "string"}},
        "run_min_distance_m": _NUM,
        "run_min_pair": {"type": "array", "items": {"type": "string"}},
        "separation_m": _NUM,
        "conflicts": {"type": "integer"},
    },
)
"""JSON schema of the bench's truth separation: the closest pair now and over the run so far."""
