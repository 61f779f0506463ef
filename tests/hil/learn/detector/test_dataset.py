"""Dataset writing: YOLO txt matching the COCO json, which pycocotools reads; renders repeat by seed."""

from __future__ import annotations

import contextlib
import io
import json
import math
from pathlib import Path

import numpy as np
import pytest
from pycocotools.coco import COCO

from hil.errors import ConfigError
from hil.learn.detector.dataset import SPLITS, SplitSpec, render_sample, split_with_count, write_dataset
from hil.sim.camera import CLASS_NAMES, BenchCamera, Frame, Scene
from hil.sim.world import Cylinder, Vec3


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("data")
    write_dataset(root, [split_with_count("train", 6), split_with_count("test", 3)])
    return root


def test_each_image_has_a_yolo_label_file_matching_its_coco_annotations(tiny_dataset: Path):
    with contextlib.redirect_stdout(io.StringIO()):
        coco = COCO(str(tiny_dataset / "annotations" / "train.json"))
    assert [c["name"] for c in coco.loadCats(coco.getCatIds())] == list(CLASS_NAMES)
    assert len(coco.getImgIds()) == 6
    total = 0
    for img in coco.loadImgs(coco.getImgIds()):
        stem = Path(img["file_name"]).stem
        assert (tiny_dataset / "images" / img["file_name"]).is_file()
        rows = [
            r.split() for r in (tiny_dataset / "labels" / "train" / f"{stem}.txt").read_text().splitlines()
        ]
        anns = coco.loadAnns(coco.getAnnIds(imgIds=img["id"]))
        assert len(rows) == len(anns)
        for r, a in zip(rows, anns, strict=True):
            x, y, w, h = a["bbox"]
            cls, cx, cy, nw, nh = int(r[0]), *map(float, r[1:])
            assert cls == a["category_id"] - 1
            assert cx * img["width"] == pytest.approx(x + w / 2, abs=0.01)
            assert cy * img["height"] == pytest.approx(y + h / 2, abs=0.01)
            assert nw * img["width"] == pytest.approx(w, abs=0.01)
            assert nh * img["height"] == pytest.approx(h, abs=0.01)
            assert 0 <= a["occlusion"] <= 0.75
        total += len(anns)
    assert total > 0
    summary = json.loads((tiny_dataset / "dataset.json").read_text())
    assert summary["classes"] == list(CLASS_NAMES)
    assert summary["splits"]["train"]["objects"] == total


def test_a_split_written_again_smaller_keeps_no_old_images_and_the_manifest_keeps_the_other_splits(
    tmp_path: Path,
):
    write_dataset(tmp_path, [split_with_count("train", 3), split_with_count("test", 2)])
    write_dataset(tmp_path, [split_with_count("train", 1)])
    assert [f.name for f in sorted((tmp_path / "images" / "train").iterdir())] == ["000000.jpg"]
    assert [f.name for f in sorted((tmp_path / "labels" / "train").iterdir())] == ["000000.txt"]
    summary = json.loads((tmp_path / "dataset.json").read_text())
    assert summary["splits"]["train"]["images"] == 1
    assert summary["splits"]["test"]["images"] == 2  # written by the first command, still listed


def test_a_corrupt_or_foreign_manifest_is_refused_by_name(tmp_path: Path):
    manifest = tmp_path / "dataset.json"
    manifest.write_text("{not json")
    with pytest.raises(ConfigError, match=r"dataset\.json: not valid JSON"):
        write_dataset(tmp_path, [split_with_count("test", 1)])
    manifest.write_text(json.dumps({"classes": ["cat", "dog"], "splits": {}}))
    with pytest.raises(ConfigError, match=r"dataset\.json: classes \['cat', 'dog'\] differ"):
        write_dataset(tmp_path, [split_with_count("test", 1)])


def test_the_same_split_and_index_render_the_same_image_and_another_split_does_not():
    a = render_sample(SPLITS["train"], 3)
    b = render_sample(SPLITS["train"], 3)
    c = render_sample(SPLITS["test"], 3)
    assert np.array_equal(a.image_bgr, b.image_bgr)
    assert a.boxes == b.boxes
    assert a.image_bgr.shape != c.image_bgr.shape or not np.array_equal(a.image_bgr, c.image_bgr)
    v = render_sample(SPLITS["val"], 3)
    assert v.image_bgr.shape != c.image_bgr.shape or not np.array_equal(v.image_bgr, c.image_bgr)
    assert len({spec.seed for spec in SPLITS.values()}) == len(SPLITS)  # no split shares another's seeds


def test_the_hard_split_has_smaller_objects_and_more_of_them_than_train():
    def stats(spec: SplitSpec) -> tuple[float, float]:
        sides, counts = [], []
        for i in range(6):
            s = render_sample(spec, i)
            counts.append(len(s.boxes))
            sides += [
                min(b.box_xyxy_px[2] - b.box_xyxy_px[0], b.box_xyxy_px[3] - b.box_xyxy_px[1]) for b in s.boxes
            ]
        return float(np.median(sides)), float(np.mean(counts))

    hard_side, hard_count = stats(SPLITS["hard"])
    train_side, train_count = stats(SPLITS["train"])
    assert hard_side < train_side
    assert hard_count > train_count


def test_an_unknown_split_name_lists_the_known_ones():
    with pytest.raises(ConfigError, match="train, test, val, hard"):
        split_with_count("validation", 3)


def test_placed_objects_never_interpenetrate(monkeypatch: pytest.MonkeyPatch):
    """Poles never stand through one another, through a pad, or through a quadcopter or ball in the air."""
    scenes: list[Scene] = []
    real_render = BenchCamera.render

    def spy(self: BenchCamera, scene: Scene, pos: Vec3, euler: Vec3) -> Frame:
        scenes.append(scene)
        return real_render(self, scene, pos, euler)

    monkeypatch.setattr(BenchCamera, "render", spy)
    for i in range(30):
        render_sample(SPLITS["train"], i)
        render_sample(SPLITS["hard"], i)
    pairs = 0
    for scene in scenes:
        poles = [o for o in scene.world.obstacles if isinstance(o, Cylinder)]
        for k, a in enumerate(poles):
            for b in poles[k + 1 :]:
                pairs += 1
                gap = math.hypot(a.center_n_m - b.center_n_m, a.center_e_m - b.center_e_m)
                assert gap >= a.radius_m + b.radius_m, (a, b)
            for t in scene.world.targets:
                flat = math.hypot(a.center_n_m - t.pos_ned_m[0], a.center_e_m - t.pos_ned_m[1])
                low_enough = -t.pos_ned_m[2] - t.size_m / 2 < a.height_m
                assert not (low_enough and flat < a.radius_m + t.size_m / 2), (a, t)
            for peer in scene.peers:
                flat = math.hypot(a.center_n_m - peer.pos_ned_m[0], a.center_e_m - peer.pos_ned_m[1])
                assert not (-peer.pos_ned_m[2] < a.height_m and flat < a.radius_m), (a, peer)
    assert pairs > 20  # the scenes do hold several poles each
