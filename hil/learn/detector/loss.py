"""The YOLOv5 loss: target assignment, box regression (CIoU or the paper's squared form), BCE obj and class.

As the reference (ultralytics/yolov5 v7.0 `utils/loss.py`) and the paper:

- Assignment: a target matches every anchor whose width and height ratios to it are all under
  `anchor_t` (4); it is assigned to its own cell and to the two neighbouring cells whose centre is within
  half a cell of it (so up to three cells per anchor and scale).
- Box (eq. 8): 1 - CIoU between the decoded prediction and the target, averaged over matches; or, with
  box_loss="squared", the paper's squared error on the sigmoid outputs, where the target's sigmoids are
  the values that decode exactly to the target box (t_xy = (offset + 0.5) / 2, t_wh = sqrt(wh / anchor) / 2).
- Objectness (eq. 2, 3): BCE with the detached, clamped IoU of the match as target (C = P(object) x IoU),
  weighted per scale by the balance [4, 1, 0.4] for P3, P4, P5.
- Class: BCE against one-hot targets (skipped with one class).
- Gains: box 0.05, obj 1.0, cls 0.5, scaled by 3 / layers, classes / 80 and (imgsz / 640)^2 as the
  reference's train.py does; the total is multiplied by the batch size.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor, nn

BALANCE = (4.0, 1.0, 0.4)


@dataclass(frozen=True, slots=True)
class LossGains:
    """Loss weights before the reference's scaling by layers, classes and image size."""

    box: float = 0.05
    obj: float = 1.0
    cls: float = 0.5
    anchor_t: float = 4.0

    def scaled(self, num_classes: int, imgsz: int, layers: int = 3) -> LossGains:
        return LossGains(
            box=self.box * 3 / layers,
            obj=self.obj * (imgsz / 640) ** 2 * 3 / layers,
            cls=self.cls * num_classes / 80 * 3 / layers,
            anchor_t=self.anchor_t,
        )


def bbox_iou(box1: Tensor, box2: Tensor, ciou: bool = False, eps: float = 1e-7) -> Tensor:
    """IoU (or CIoU) of matching rows of two (n, 4) cx, cy, w, h tensors."""
    (x1, y1, w1, h1), (x2, y2, w2, h2) = box1.unbind(-1), box2.unbind(-1)
    b1_x1, b1_x2, b1_y1, b1_y2 = x1 - w1 / 2, x1 + w1 / 2, y1 - h1 / 2, y1 + h1 / 2
    b2_x1, b2_x2, b2_y1, b2_y2 = x2 - w2 / 2, x2 + w2 / 2, y2 - h2 / 2, y2 + h2 / 2
    inter = (torch.min(b1_x2, b2_x2) - torch.max(b1_x1, b2_x1)).clamp(0) * (
        torch.min(b1_y2, b2_y2) - torch.max(b1_y1, b2_y1)
    ).clamp(0)
    union = w1 * h1 + w2 * h2 - inter + eps
    iou = inter / union
    if not ciou:
        return iou
    cw = torch.max(b1_x2, b2_x2) - torch.min(b1_x1, b2_x1)
    ch = torch.max(b1_y2, b2_y2) - torch.min(b1_y1, b2_y1)
    c2 = cw**2 + ch**2 + eps  # enclosing box diagonal squared
    rho2 = (x2 - x1) ** 2 + (y2 - y1) ** 2  # centre distance squared
    v = (4 / math.pi**2) * (torch.atan(w2 / (h2 + eps)) - torch.atan(w1 / (h1 + eps))) ** 2
    with torch.no_grad():
        alpha = v / (v - iou + (1 + eps))
    return iou - (rho2 / c2 + v * alpha)


@dataclass(frozen=True)
class Assigned:
    """Matches at one scale: image, anchor, cell row and column, class, box in grid units, anchor."""

    image: Tensor
    anchor: Tensor
    gj: Tensor
    gi: Tensor
    cls: Tensor
    box: Tensor  # (n, 4): offset of the centre from the cell corner, w, h (grid units)
    anchor_wh: Tensor  # (n, 2) grid units


def build_targets(
    shapes: list[tuple[int, int]], targets: Tensor, anchors_grid: Tensor, anchor_t: float = 4.0
) -> list[Assigned]:
    """The reference's assignment for targets (n, 6) = image, class, cx, cy, w, h (normalised 0..1).

    shapes holds (ny, nx) per scale; anchors_grid is (scales, anchors, 2) in grid units of each scale.
    """
    na = anchors_grid.shape[1]
    nt = targets.shape[0]
    out = []
    ai = torch.arange(na, dtype=targets.dtype).view(na, 1).repeat(1, nt)
    t_all = torch.cat((targets.repeat(na, 1, 1), ai[..., None]), 2)  # (na, nt, 7)
    g = 0.5
    off = torch.tensor([[0, 0], [1, 0], [0, 1], [-1, 0], [0, -1]], dtype=targets.dtype) * g
    for i, (ny, nx) in enumerate(shapes):
        anchors = anchors_grid[i]
        gain = torch.tensor([1, 1, nx, ny, nx, ny, 1], dtype=targets.dtype)
        t = t_all * gain
        if nt:
            r = t[..., 4:6] / anchors[:, None]
            keep = torch.max(r, 1 / r).max(2)[0] < anchor_t
            t = t[keep]
            gxy = t[:, 2:4]
            gxi = gain[[2, 3]] - gxy
            j, k = ((gxy % 1 < g) & (gxy > 1)).T
            left, m = ((gxi % 1 < g) & (gxi > 1)).T
            sel = torch.stack((torch.ones_like(j), j, k, left, m))
            t = t.repeat((5, 1, 1))[sel]
            offsets = (torch.zeros_like(gxy)[None] + off[:, None])[sel]
        else:
            t = t_all[0]
            offsets = torch.zeros((0, 2), dtype=targets.dtype)
        b, c = t[:, 0].long(), t[:, 1].long()
        gxy, gwh, a = t[:, 2:4], t[:, 4:6], t[:, 6].long()
        gij = (gxy - offsets).long()
        gi = gij[:, 0].clamp(0, nx - 1)
        gj = gij[:, 1].clamp(0, ny - 1)
        out.append(Assigned(b, a, gj, gi, c, torch.cat((gxy - gij, gwh), 1), anchors[a]))
    return out


class YoloLoss(nn.Module):
    """Sum of box, objectness and class losses over the three scales; see the module docstring."""

    def __init__(
        self,
        anchors_px: Tensor,
        num_classes: int,
        imgsz: int,
        gains: LossGains | None = None,
        *,
        box_loss: str = "ciou",
        strides: tuple[int, ...] = (8, 16, 32),
    ) -> None:
        super().__init__()
        if box_loss not in ("ciou", "squared"):
            raise ValueError(f"box_loss {box_loss!r}: expected 'ciou' or 'squared'")
        self.nc = num_classes
        self.gains = (gains or LossGains()).scaled(num_classes, imgsz, anchors_px.shape[0])
        self.box_loss = box_loss
        self.anchors_grid = anchors_px / torch.tensor(strides, dtype=torch.float32).view(-1, 1, 1)
        self.bce = nn.BCEWithLogitsLoss()

    def forward(self, preds: list[Tensor], targets: Tensor) -> tuple[Tensor, Tensor]:
        """Total loss (times batch size) and the detached (box, obj, cls) parts."""
        shapes = [(int(p.shape[2]), int(p.shape[3])) for p in preds]
        assigned = build_targets(shapes, targets, self.anchors_grid, self.gains.anchor_t)
        dtype = preds[0].dtype
        lbox = torch.zeros((), dtype=dtype)
        lobj = torch.zeros((), dtype=dtype)
        lcls = torch.zeros((), dtype=dtype)
        for i, (p, a) in enumerate(zip(preds, assigned, strict=True)):
            tobj = torch.zeros(p.shape[:4], dtype=dtype)
            n = a.image.shape[0]
            if n:
                ps = p[a.image, a.anchor, a.gj, a.gi]
                pxy = ps[:, :2].sigmoid() * 2 - 0.5
                pwh = (ps[:, 2:4].sigmoid() * 2) ** 2 * a.anchor_wh
                iou = bbox_iou(torch.cat((pxy, pwh), 1), a.box, ciou=True)
                if self.box_loss == "ciou":
                    lbox = lbox + (1.0 - iou).mean()
                else:
                    lbox = lbox + squared_box_loss(ps[:, :4], a.box, a.anchor_wh)
                tobj[a.image, a.anchor, a.gj, a.gi] = iou.detach().clamp(0).to(dtype)
                if self.nc > 1:
                    t = torch.zeros_like(ps[:, 5:])
                    t[torch.arange(n), a.cls] = 1.0
                    lcls = lcls + self.bce(ps[:, 5:], t)
            lobj = lobj + self.bce(p[..., 4], tobj) * BALANCE[i]
        g = self.gains
        lbox, lobj, lcls = lbox * g.box, lobj * g.obj, lcls * g.cls
        bs = preds[0].shape[0]
        return (lbox + lobj + lcls) * bs, torch.stack((lbox, lobj, lcls)).detach()


def squared_box_loss(t: Tensor, box: Tensor, anchor_wh: Tensor) -> Tensor:
    """The paper's eq. 8: squared error between predicted and target sigmoids of x, y, w, h (mean of sums).

    t: raw outputs (n, 4); box: target offset and size in grid units; the target sigmoids invert the decoding.
    """
    s = t.sigmoid()
    txy = ((box[:, :2] + 0.5) / 2).clamp(0, 1)
    twh = (torch.sqrt(box[:, 2:4] / anchor_wh) / 2).clamp(0, 1)
    return ((s[:, :2] - txy) ** 2 + (s[:, 2:4] - twh) ** 2).sum(1).mean()
