"""The live view's conversions, decoded as Foxglove decodes them: a covariance ellipsoid's axes and sizes
give back the covariance (in ENU), a NED attitude its ENU quaternion, a non-finite covariance a point."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from foxglove.messages import SpherePrimitive
from google.protobuf import descriptor_pb2, descriptor_pool, json_format, message_factory

from edge.core.types import Cov3
from edge.live import scene

P = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def decoded(msg: Any) -> dict[str, Any]:
    """`msg` encoded by foxglove-sdk and decoded by google.protobuf from the schema it carries."""
    schema = type(msg).get_schema()
    fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
    return dict(json_format.MessageToDict(cls.FromString(msg.encode())))


def rotation(q: dict[str, float]) -> np.ndarray:
    x, y, z, w = (q.get(k, 0.0) for k in "xyzw")
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def test_each_ellipsoid_gives_back_its_covariance_in_enu() -> None:
    rng = np.random.default_rng(7)
    covs: list[Cov3] = []
    positions = []
    for _ in range(20):
        a = rng.normal(size=(3, 3))
        c = a @ a.T * rng.uniform(0.01, 2.0) + np.eye(3) * 1e-4
        covs.append(tuple(tuple(float(x) for x in row) for row in c))  # type: ignore[misc]
        positions.append(tuple(float(x) for x in rng.normal(scale=20.0, size=3)))
    for (pose, size), cov, pos in zip(scene.ellipsoids(positions, covs), covs, positions, strict=True):
        d = decoded(SpherePrimitive(pose=pose, size=size))
        r = rotation(d["pose"]["orientation"])
        assert r @ r.T == pytest.approx(np.eye(3), abs=1e-9) and np.linalg.det(r) == pytest.approx(1.0)
        sig = np.array([d["size"].get(k, 0.0) for k in "xyz"]) / (2 * scene.TRACK_SIGMA_K)
        assert r @ np.diag(sig**2) @ r.T == pytest.approx(P @ np.array(cov) @ P, abs=1e-9)
        p = d["pose"]["position"]
        assert [p.get(k, 0.0) for k in "xyz"] == pytest.approx([pos[1], pos[0], -pos[2]])
    assert scene.ellipsoids([], []) == []


def test_a_covariance_that_is_not_finite_is_drawn_as_a_point() -> None:
    pose, size = scene.ellipsoid((1.0, 2.0, -3.0), ((math.nan, 0, 0), (0, 1, 0), (0, 0, 1)))
    d = decoded(SpherePrimitive(pose=pose, size=size))
    assert d.get("size", {}) == {} and d["pose"]["position"] == {"x": 2.0, "y": 1.0, "z": 3.0}


@pytest.mark.parametrize(
    ("euler", "body_x_enu"),
    [
        ((0.0, 0.0, 0.0), (0.0, 1.0, 0.0)),  # heading north: forward is +y (north) in ENU
        ((0.0, 0.0, math.pi / 2), (1.0, 0.0, 0.0)),  # east
        ((0.0, 0.3, 0.0), (0.0, math.cos(0.3), math.sin(0.3))),  # nose up 0.3 rad, heading north
    ],
)
def test_a_ned_attitude_turns_the_body_forward_axis_where_it_points(
    euler: tuple[float, float, float], body_x_enu: tuple[float, float, float]
) -> None:
    r = rotation(decoded(scene.attitude_enu(euler)))
    assert r[:, 0] == pytest.approx(body_x_enu, abs=1e-12)
    assert r[:, 2] @ np.array([0.0, 0.0, 1.0]) == pytest.approx(math.cos(euler[1]), abs=1e-12)  # body up
