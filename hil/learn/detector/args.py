"""The training arguments, kept free of torch so `hil --help` and the CLI parser load without it."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


@dataclass
class TrainArgs:
    """Everything a training run depends on (saved as config.json in the run directory)."""

    data: Path = Path("runs/detector/data")
    """Dataset root written by `hil detector dataset` (images/, labels/, annotations/)."""
    runs: Path = Path("runs/detector")
    """Parent folder of run directories."""
    name: str = "yolov5n"
    """Run name prefix; the directory is NAME-sSEED-COMMIT."""
    seed: int = 0
    """Seed of torch, numpy and Python's random: the same seed and data give the same weights."""
    epochs: int = 12
    """Passes over the train split."""
    max_batches: int = 0
    """Stop after this many batches in total (0: no limit); smoke tests use a handful."""
    batch_size: int = 16
    """Images per optimizer step."""
    imgsz: int = 320
    """Square input size in pixels (a multiple of 32)."""
    optimizer: str = "sgd"
    """'sgd' (momentum, Nesterov, the reference's default) or 'adam' (the paper's choice)."""
    lr0: float = 0.01
    """Initial learning rate (the reference uses 0.01 for SGD, 0.001 for Adam)."""
    lrf: float = 0.01
    """Final learning rate as a fraction of lr0 (cosine decay)."""
    momentum: float = 0.937
    """SGD momentum, or Adam's beta1."""
    weight_decay: float = 5e-4
    """L2 penalty on convolution weights (not on BatchNorm or biases)."""
    warmup_batches: int = 300
    """Batches of linear learning-rate warm-up (bias lr from 0.1 down, momentum from 0.8 up)."""
    box_loss: str = "ciou"
    """'ciou' (reference) or 'squared' (the paper's eq. 8)."""
    fit_anchors: bool = True
    """Fit anchors by k-means to the train labels when the default anchors' best possible recall < 0.98."""
    ema_decay: float = 0.9999
    """Decay of the exponential moving average of the weights (the reference's ModelEMA)."""
    ema_tau: float = 500.0
    """EMA warm-up: decay = ema_decay * (1 - exp(-updates / ema_tau))."""
    val_images: int = 200
    """Validation ('val', or 'test' where the data has no val split) images scored after every epoch for the
    curves and best.safetensors; 0 skips it."""
    checkpoint_every: int = 50
    """Batches between checkpoints (last.safetensors)."""
    threads: int = 1
    """torch intra-op threads: 1 leaves the machine's other core to other work."""
    init_weights: Path | None = None
    """Start from these weights (a .safetensors from an earlier run, anchors included) instead of scratch."""
    resume: Path | None = None
    """A run directory to continue from its last.safetensors (arguments from its config, except threads and
    progress, which are this command's)."""
    progress: bool = True
    """Show a tqdm progress bar."""
    extra: dict[str, Any] = field(default_factory=dict)
    """Free-form notes copied into config.json (e.g. the dataset command)."""
