"""Decoding, IoU/CIoU, target assignment and the loss terms against values worked out by hand."""

from __future__ import annotations

import math

import pytest
import torch

from hil.learn.detector.loss import BALANCE, LossGains, YoloLoss, bbox_iou, build_targets, squared_box_loss
from hil.learn.detector.model import DEFAULT_ANCHORS, YoloV5, decode, parameter_count

torch.set_num_threads(1)


def test_decoding_zero_outputs_puts_the_box_at_the_cell_centre_with_the_anchor_size():
    # sigmoid(0) = 0.5: xy = (2 * 0.5 - 0.5 + grid) * stride = (grid + 0.5) * stride; wh = anchor.
    raw = [torch.zeros(1, 3, 2, 4, 7), torch.zeros(1, 3, 1, 2, 7), torch.zeros(1, 3, 1, 1, 7)]
    anchors = torch.tensor(DEFAULT_ANCHORS, dtype=torch.float32).view(3, 3, 2)
    out = decode(raw, anchors, torch.tensor([8.0, 16.0, 32.0]))
    assert out.shape == (1, 3 * 8 + 3 * 2 + 3, 7)
    # Row order: anchor, then cell row, then column; P3 anchor 0, cell (row 1, col 2):
    row = out[0, 0 * 8 + 1 * 4 + 2]
    assert row[:4].tolist() == pytest.approx([(2 + 0.5) * 8, (1 + 0.5) * 8, 10.0, 13.0])
    assert row[4:].tolist() == pytest.approx([0.5, 0.5, 0.5])


def test_decoding_saturated_outputs_reaches_the_reference_bounds():
    big = torch.full((1, 1, 1, 1, 6), 30.0)
    out = decode([big, big, big], torch.ones(3, 1, 2) * 10, torch.tensor([8.0, 16.0, 32.0]))
    # sigmoid -> 1: xy = (2 - 0.5 + 0) * stride = 1.5 * stride; wh = 4 * anchor.
    assert out[0, 0, :4].tolist() == pytest.approx([12.0, 12.0, 40.0, 40.0])
    assert out[0, 2, :2].tolist() == pytest.approx([48.0, 48.0])


def test_yolov5n_has_the_reference_size_and_three_output_scales():
    m = YoloV5(5)
    assert 1.70e6 < parameter_count(m) < 1.80e6  # reference YOLOv5n: 1.9 M with 80 classes
    m.train()
    outs = m(torch.zeros(1, 3, 64, 96))
    assert [tuple(o.shape) for o in outs] == [(1, 3, 8, 12, 10), (1, 3, 4, 6, 10), (1, 3, 2, 3, 10)]
    m.eval()
    with torch.no_grad():
        assert tuple(m(torch.zeros(1, 3, 64, 96)).shape) == (1, 3 * (96 + 24 + 6), 10)


def test_iou_and_ciou_of_two_offset_squares():
    a = torch.tensor([[0.0, 0.0, 2.0, 2.0]])
    b = torch.tensor([[1.0, 0.0, 2.0, 2.0]])
    # Intersection 1 x 2 = 2, union 4 + 4 - 2 = 6; enclosing box 3 x 2 (diagonal^2 13), centres 1 apart.
    assert bbox_iou(a, b).item() == pytest.approx(1 / 3, abs=1e-6)
    assert bbox_iou(a, b, ciou=True).item() == pytest.approx(1 / 3 - 1 / 13, abs=1e-6)


def test_ciou_adds_the_aspect_ratio_term():
    a = torch.tensor([[0.0, 0.0, 2.0, 1.0]])
    b = torch.tensor([[0.0, 0.0, 1.0, 1.0]])
    iou = 0.5
    v = 4 / math.pi**2 * (math.atan(1.0) - math.atan(2.0)) ** 2
    alpha = v / (v - iou + 1)
    assert bbox_iou(a, b, ciou=True).item() == pytest.approx(iou - v * alpha, abs=1e-6)


def test_a_target_is_assigned_to_matching_anchors_and_the_two_nearer_neighbour_cells():
    # One 64 px image: P3 is 8x8. Target centre (0.3, 0.55) -> grid (2.4, 4.4), size 0.1 -> 0.8 cells.
    targets = torch.tensor([[0.0, 1.0, 0.3, 0.55, 0.1, 0.1]])
    anchors_grid = torch.tensor([[[1.0, 1.0], [2.0, 2.0], [4.0, 4.0]]] * 3)
    p3 = build_targets([(8, 8), (4, 4), (2, 2)], targets, anchors_grid)[0]
    # Size ratios 1.25, 2.5, 5: anchors 0 and 1 are under 4. The centre is in the left and top halves of
    # cell (2, 4), so cells (1, 4) and (2, 3) also get it: 2 anchors x 3 cells.
    cells = sorted(zip(p3.anchor.tolist(), p3.gi.tolist(), p3.gj.tolist(), strict=True))
    assert cells == [(0, 1, 4), (0, 2, 3), (0, 2, 4), (1, 1, 4), (1, 2, 3), (1, 2, 4)]
    own = (p3.gi == 2) & (p3.gj == 4)
    assert p3.box[own][0].tolist() == pytest.approx([0.4, 0.4, 0.8, 0.8], abs=1e-5)
    left = (p3.gi == 1) & (p3.gj == 4)
    assert p3.box[left][0].tolist()[:2] == pytest.approx([1.4, 0.4], abs=1e-5)
    assert set(p3.cls.tolist()) == {1}


def test_the_squared_box_loss_is_zero_where_outputs_decode_to_the_target():
    box = torch.tensor([[0.3, 1.2, 0.7, 2.5]])  # offset x, y and w, h in cells
    anchor = torch.tensor([[1.0, 2.0]])
    s_xy = (box[:, :2] + 0.5) / 2
    s_wh = torch.sqrt(box[:, 2:] / anchor) / 2
    t = torch.logit(torch.cat((s_xy, s_wh), 1))
    assert squared_box_loss(t, box, anchor).item() == pytest.approx(0.0, abs=1e-10)
    # One coordinate off by 0.1 in sigmoid space costs 0.1^2.
    t2 = t.clone()
    t2[0, 0] = torch.logit(s_xy[0, 0] + 0.1)
    assert squared_box_loss(t2, box, anchor).item() == pytest.approx(0.01, rel=1e-4)


def test_with_no_objects_the_loss_is_the_balanced_objectness_bce_of_every_cell():
    imgsz, bs = 64, 2
    loss_fn = YoloLoss(torch.tensor(DEFAULT_ANCHORS, dtype=torch.float32).view(3, 3, 2), 5, imgsz)
    preds = [torch.zeros(bs, 3, 8, 8, 10), torch.zeros(bs, 3, 4, 4, 10), torch.zeros(bs, 3, 2, 2, 10)]
    total, parts = loss_fn(preds, torch.zeros((0, 6)))
    # BCE(0 logit, target 0) = ln 2 at every cell; each scale weighted by the balance [4, 1, 0.4];
    # obj gain 1.0 * (64 / 640)^2; the total is multiplied by the batch size.
    obj = sum(BALANCE) * math.log(2) * (imgsz / 640) ** 2
    assert parts.tolist() == pytest.approx([0.0, obj, 0.0], rel=1e-6)
    assert total.item() == pytest.approx(obj * bs, rel=1e-6)


def test_the_reference_gains_scale_with_classes_and_image_size():
    g = LossGains().scaled(num_classes=5, imgsz=320)
    assert (g.box, g.obj, g.cls) == pytest.approx((0.05, 0.25, 0.5 * 5 / 80))


def test_a_perfect_box_costs_no_box_loss_and_its_objectness_target_is_one():
    # P3 anchor (10, 13) px at stride 8, a 64 px image; the target is exactly what zero outputs decode to
    # in cell (2, 4): centre (2.5, 4.5) cells, size 1.25 x 1.625 cells. Centres on half cells get no
    # neighbours, and the other anchors are over the ratio 4 (P3 a1 30/10 = 3 would match: use one anchor).
    anchors = torch.tensor([[[10.0, 13.0]], [[500.0, 500.0]], [[900.0, 900.0]]])
    loss_fn = YoloLoss(anchors, 2, 64)
    target = torch.tensor([[0.0, 0.0, 2.5 / 8, 4.5 / 8, 10 / 64, 13 / 64]])
    preds = [torch.zeros(1, 1, 8, 8, 7), torch.zeros(1, 1, 4, 4, 7), torch.zeros(1, 1, 2, 2, 7)]
    preds[0][0, 0, 4, 2, 4] = 20.0  # confident objectness where the object is
    preds[0][0, 0, 4, 2, 5] = 20.0  # and the right class
    preds[0][0, 0, 4, 2, 6] = -20.0
    for p in preds:
        p[..., 4][p[..., 4] == 0] = -20.0  # confident background elsewhere
    _, parts = loss_fn(preds, target)
    assert parts.tolist() == pytest.approx([0.0, 0.0, 0.0], abs=1e-6)
