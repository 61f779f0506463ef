"""YOLOv5 in plain torch (v6/v7 layout): Conv-BN-SiLU, C3, SPPF, a PAN neck and three anchor-based heads.

`YoloV5(num_classes, depth=0.33, width=0.25)` is YOLOv5n. Training mode returns the raw head maps, shaped
(batch, anchors, ny, nx, 5 + classes); eval mode returns them decoded as the paper's eq. 4-7 in the
reference's form (one row per anchor and cell, boxes in input pixels, objectness and class scores after the
sigmoid):

    xy = (2 * sigmoid(t_xy) - 0.5 + grid) * stride        (scale_xy = 2 in the paper's notation)
    wh = (2 * sigmoid(t_wh))^2 * anchor                    (bounded, unlike p * exp(t))
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Final

import torch
from torch import Tensor, nn

#: The reference's COCO anchors in pixels, (w, h) per anchor, P3/8, P4/16, P5/32.
DEFAULT_ANCHORS: Final[tuple[tuple[float, ...], ...]] = (
    (10, 13, 16, 30, 33, 23),
    (30, 61, 62, 45, 59, 119),
    (116, 90, 156, 198, 373, 326),
)
STRIDES: Final[tuple[int, int, int]] = (8, 16, 32)


class Conv(nn.Module):
    """Conv2d (no bias) -> BatchNorm -> SiLU, 'same' padding."""

    def __init__(self, c1: int, c2: int, k: int = 1, s: int = 1, p: int | None = None) -> None:
        super().__init__()
        self.conv = nn.Conv2d(c1, c2, k, s, k // 2 if p is None else p, bias=False)
        self.bn = nn.BatchNorm2d(c2, eps=1e-3, momentum=0.03)
        self.act = nn.SiLU()

    def forward(self, x: Tensor) -> Tensor:
        return self.act(self.bn(self.conv(x)))  # type: ignore[no-any-return]


class Bottleneck(nn.Module):
    def __init__(self, c1: int, c2: int, shortcut: bool = True, e: float = 0.5) -> None:
        super().__init__()
        c_ = int(c2 * e)
        self.cv1 = Conv(c1, c_, 1)
        self.cv2 = Conv(c_, c2, 3)
        self.add = shortcut and c1 == c2

    def forward(self, x: Tensor) -> Tensor:
        y = self.cv2(self.cv1(x))
        return x + y if self.add else y  # type: ignore[no-any-return]


class C3(nn.Module):
    """CSP bottleneck with three convolutions."""

    def __init__(self, c1: int, c2: int, n: int = 1, shortcut: bool = True) -> None:
        super().__init__()
        c_ = c2 // 2
        self.cv1 = Conv(c1, c_, 1)
        self.cv2 = Conv(c1, c_, 1)
        self.cv3 = Conv(2 * c_, c2, 1)
        self.m = nn.Sequential(*(Bottleneck(c_, c_, shortcut, e=1.0) for _ in range(n)))

    def forward(self, x: Tensor) -> Tensor:
        return self.cv3(torch.cat((self.m(self.cv1(x)), self.cv2(x)), 1))  # type: ignore[no-any-return]


class SPPF(nn.Module):
    """Spatial pyramid pooling, fast: three chained 5x5 max-pools instead of 5, 9 and 13 in parallel."""

    def __init__(self, c1: int, c2: int, k: int = 5) -> None:
        super().__init__()
        c_ = c1 // 2
        self.cv1 = Conv(c1, c_, 1)
        self.cv2 = Conv(c_ * 4, c2, 1)
        self.m = nn.MaxPool2d(k, 1, k // 2)

    def forward(self, x: Tensor) -> Tensor:
        x = self.cv1(x)
        y1 = self.m(x)
        y2 = self.m(y1)
        return self.cv2(torch.cat((x, y1, y2, self.m(y2)), 1))  # type: ignore[no-any-return]


class Detect(nn.Module):
    """Three 1x1 heads, one per scale; anchors are stored in pixels as a buffer (saved with the weights)."""

    anchors: Tensor
    stride: Tensor

    def __init__(self, num_classes: int, anchors: Tensor, channels: Sequence[int]) -> None:
        super().__init__()
        self.nc = num_classes
        self.no = num_classes + 5
        self.nl = anchors.shape[0]
        self.na = anchors.shape[1]
        self.register_buffer("anchors", anchors.clone().float())  # (nl, na, 2) pixels
        self.register_buffer("stride", torch.tensor(STRIDES, dtype=torch.float32))
        self.m = nn.ModuleList(nn.Conv2d(c, self.no * self.na, 1) for c in channels)
        self._init_biases()

    def _init_biases(self) -> None:
        # The reference's prior: about 8 objects per 640x640 image, class scores near 0.6 / nc.
        for conv, s in zip(self.m, STRIDES, strict=True):
            if not isinstance(conv, nn.Conv2d) or conv.bias is None:
                continue
            b = conv.bias.view(self.na, -1)
            with torch.no_grad():
                b[:, 4] += math.log(8 / (640 / s) ** 2)
                b[:, 5:] += math.log(0.6 / (self.nc - 0.99))

    def forward(self, xs: list[Tensor]) -> list[Tensor] | Tensor:
        raw = []
        for i, x in enumerate(xs):
            y = self.m[i](x)
            bs, _, ny, nx = y.shape
            raw.append(y.view(bs, self.na, self.no, ny, nx).permute(0, 1, 3, 4, 2).contiguous())
        if self.training:
            return raw
        return decode(raw, self.anchors, self.stride)


def decode(raw: Sequence[Tensor], anchors: Tensor, strides: Tensor) -> Tensor:
    """Raw head maps -> (batch, rows, 5 + nc): cx, cy, w, h in pixels, objectness, class scores."""
    out = []
    for i, p in enumerate(raw):
        bs, na, ny, nx, no = p.shape
        yv, xv = torch.meshgrid(
            torch.arange(ny, dtype=p.dtype, device=p.device),
            torch.arange(nx, dtype=p.dtype, device=p.device),
            indexing="ij",
        )
        grid = torch.stack((xv, yv), 2).view(1, 1, ny, nx, 2)
        anchor = anchors[i].view(1, na, 1, 1, 2)
        s = p.sigmoid()
        xy = (s[..., :2] * 2 - 0.5 + grid) * strides[i]
        wh = (s[..., 2:4] * 2) ** 2 * anchor
        out.append(torch.cat((xy, wh, s[..., 4:]), -1).view(bs, -1, no))
    return torch.cat(out, 1)


def _n(n: int, depth: float) -> int:
    return max(round(n * depth), 1) if n > 1 else n


def _c(c: int, width: float) -> int:
    return int(math.ceil(c * width / 8) * 8)


class YoloV5(nn.Module):
    """YOLOv5 backbone (CSP-Darknet with SPPF), PAN neck and Detect head, scaled by depth and width."""

    def __init__(
        self,
        num_classes: int,
        anchors: Sequence[Sequence[float]] = DEFAULT_ANCHORS,
        depth: float = 0.33,
        width: float = 0.25,
    ) -> None:
        super().__init__()
        if num_classes < 1:
            raise ValueError(f"num_classes: expected >= 1, got {num_classes}")
        a = torch.tensor([list(map(float, row)) for row in anchors]).view(len(anchors), -1, 2)
        if a.shape[0] != 3:
            raise ValueError(f"anchors: expected 3 scales (P3, P4, P5), got {a.shape[0]}")
        self.num_classes = num_classes
        self.depth = depth
        self.width = width
        c64, c128, c256, c512, c1024 = (_c(c, width) for c in (64, 128, 256, 512, 1024))
        self.b0 = Conv(3, c64, 6, 2, 2)  # P1/2
        self.b1 = Conv(c64, c128, 3, 2)  # P2/4
        self.b2 = C3(c128, c128, _n(3, depth))
        self.b3 = Conv(c128, c256, 3, 2)  # P3/8
        self.b4 = C3(c256, c256, _n(6, depth))
        self.b5 = Conv(c256, c512, 3, 2)  # P4/16
        self.b6 = C3(c512, c512, _n(9, depth))
        self.b7 = Conv(c512, c1024, 3, 2)  # P5/32
        self.b8 = C3(c1024, c1024, _n(3, depth))
        self.b9 = SPPF(c1024, c1024, 5)
        self.h10 = Conv(c1024, c512, 1)
        self.h13 = C3(c512 * 2, c512, _n(3, depth), shortcut=False)
        self.h14 = Conv(c512, c256, 1)
        self.h17 = C3(c256 * 2, c256, _n(3, depth), shortcut=False)  # P3 out
        self.h18 = Conv(c256, c256, 3, 2)
        self.h20 = C3(c256 * 2, c512, _n(3, depth), shortcut=False)  # P4 out
        self.h21 = Conv(c512, c512, 3, 2)
        self.h23 = C3(c512 * 2, c1024, _n(3, depth), shortcut=False)  # P5 out
        self.up = nn.Upsample(scale_factor=2, mode="nearest")
        self.detect = Detect(num_classes, a, (c256, c512, c1024))

    def forward(self, x: Tensor) -> list[Tensor] | Tensor:
        x = self.b2(self.b1(self.b0(x)))
        p3 = self.b4(self.b3(x))
        p4 = self.b6(self.b5(p3))
        p5 = self.b9(self.b8(self.b7(p4)))
        h10 = self.h10(p5)
        h14 = self.h14(self.h13(torch.cat((self.up(h10), p4), 1)))
        o3 = self.h17(torch.cat((self.up(h14), p3), 1))
        o4 = self.h20(torch.cat((self.h18(o3), h14), 1))
        o5 = self.h23(torch.cat((self.h21(o4), h10), 1))
        return self.detect([o3, o4, o5])  # type: ignore[no-any-return]

    @property
    def anchors_px(self) -> Tensor:
        """Anchors (3, 3, 2) in input pixels."""
        return self.detect.anchors


def parameter_count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def recalibrate_batchnorm(model: nn.Module, images: Iterable[Tensor]) -> int:
    """Give every BatchNorm the statistics of its input on `images`, keeping the eval-mode function.

    An exported model has each BatchNorm folded into its convolution (`export.torch_from_onnx` rebuilds it
    with identity BatchNorms), so its running statistics say nothing about the data and a training step,
    which normalises by the batch's own statistics, would change every layer at once. With the measured
    mean m' and variance v' of a BatchNorm's input, the scale g' = g * sqrt(v' + eps) / sqrt(v + eps) and
    shift b' = b + g * (m' - m) / sqrt(v + eps) give the same output in eval mode, and training mode then
    starts from (nearly) the same function. Returns the number of BatchNorms recalibrated.
    """
    bns = [m for m in model.modules() if isinstance(m, nn.BatchNorm2d)]
    sums: dict[int, list[Tensor]] = {}

    def hook(bn: nn.Module, inputs: tuple[Tensor, ...]) -> None:
        z = inputs[0].detach().double()
        batch = [z.sum(dim=(0, 2, 3)), (z * z).sum(dim=(0, 2, 3)), torch.tensor(z.numel() / z.shape[1])]
        acc = sums.get(id(bn))
        sums[id(bn)] = batch if acc is None else [a + b for a, b in zip(acc, batch, strict=True)]

    was_training = model.training
    model.eval()
    handles = [bn.register_forward_pre_hook(hook) for bn in bns]
    try:
        with torch.no_grad():
            for x in images:
                model(x)
    finally:
        for h in handles:
            h.remove()
    if len(sums) != len(bns):
        raise ValueError(f"recalibrate_batchnorm: {len(bns) - len(sums)} BatchNorms saw no input")
    with torch.no_grad():
        for bn in bns:
            s, sq, n = sums[id(bn)]
            mean = s / n
            var = (sq / n - mean * mean).clamp_min(0.0)
            assert bn.running_mean is not None and bn.running_var is not None and bn.weight is not None
            old_std = (bn.running_var.double() + bn.eps).sqrt()
            gain = bn.weight.double() / old_std
            new_bias = bn.bias.double() + gain * (mean - bn.running_mean.double())
            bn.weight.copy_(gain * (var + bn.eps).sqrt())
            bn.bias.copy_(new_bias)
            bn.running_mean.copy_(mean)
            bn.running_var.copy_(var)
    model.train(was_training)
    return len(bns)
