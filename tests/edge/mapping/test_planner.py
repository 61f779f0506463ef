"""The exploration planner's flight plane: clearance round what is occupied and round its unseen rest."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from edge.mapping.builder import MapBuilder, MapView
from edge.mapping.occupancy import FREE, OCCUPIED, UNKNOWN, MapConfig, MapError, MissionBox
from edge.mapping.planner import PlanParams, flight_plane, plan_path

BOX = MissionBox((0.0, 0.0, -4.0), (20.0, 20.0, 0.0))


def _view() -> MapView:
    """A shelf whose south face was seen from n = 6 (occupied cells at n 8.0-8.4, e 4-12) and whose
    length beyond e = 12 is unseen (unknown); everything south of the face is free, north unknown."""
    view = MapBuilder(MapConfig(box=BOX, resolution_m=0.2, pool_bytes=8 * 1024 * 1024)).view(0)
    labels = np.full(view.labels.shape, UNKNOWN, dtype=np.int8)
    g = view.grid_m
    n_face = round(8.0 / g)
    labels[:n_face, :, :] = FREE
    labels[n_face, round(4.0 / g) : round(12.0 / g), :] = OCCUPIED
    return dataclasses.replace(view, labels=labels)


def test_unknown_cells_next_to_an_occupied_face_are_blocked_only_when_asked() -> None:
    view = _view()
    g = view.grid_m
    beyond = (8.0 + g / 2, 12.0 + 0.5)  # unknown, next to the seen face's end
    far = (8.0 + g / 2, 16.0)  # unknown, far from anything occupied
    plain = flight_plane(view, -2.0, PlanParams(clearance_m=0.0))
    assert plain.is_blocked((8.0 + g / 2, 8.0)) and not plain.is_blocked(beyond)
    wary = flight_plane(view, -2.0, PlanParams(clearance_m=0.0, unknown_near_occupied_m=1.0))
    assert wary.is_blocked(beyond) and not wary.is_blocked(far)
    assert not wary.is_blocked((7.0, 8.0))  # known free space stays free
    # with the clearance on top, a path from the south round the shelf's end to the north keeps off
    # the unseen corner: it passes further east than the plain plane's path
    params = PlanParams(clearance_m=0.6)
    a, b = (6.0, 10.0), (10.0, 10.0)
    plain_path = plan_path(flight_plane(view, -2.0, params), a, b, params)
    wary_params = dataclasses.replace(params, unknown_near_occupied_m=1.0)
    wary_path = plan_path(flight_plane(view, -2.0, wary_params), a, b, wary_params)
    assert plain_path is not None and wary_path is not None
    row = [p for p in plain_path if abs(p[0] - 8.2) < 0.3]
    wary_row = [p for p in wary_path if abs(p[0] - 8.2) < 0.3]
    assert min(p[1] for p in wary_row) >= min(p[1] for p in row) + 0.7


def test_a_negative_unknown_clearance_is_refused() -> None:
    with pytest.raises(MapError, match="unknown_near_occupied_m"):
        PlanParams(unknown_near_occupied_m=-0.5)
