"""Training entry point for the bench detector (`hil detector train`), top to bottom like a CleanRL file.

A run directory `RUNS/NAME-sSEED-COMMIT` holds config.json (the arguments, seed, git commit, anchors),
curves.csv and curves.png (losses and validation mAP per epoch, on `val`), last.safetensors (a checkpoint
written every `checkpoint_every` batches and at each epoch end, from which `--resume` goes on bit for bit at
the same `--threads`; a resume takes its threads and progress bar from its own command line, the rest from
the run) and best.safetensors / final.safetensors (EMA weights only). Nothing is pickled.
"""

from __future__ import annotations

import csv
import itertools
import json
import logging
import math
import random
import subprocess
import time
import warnings
from collections.abc import Mapping
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from torch import nn

from hil.errors import ConfigError
from hil.learn.detector.anchors import fit_anchors, label_wh
from hil.learn.detector.args import TrainArgs
from hil.learn.detector.checkpoint import (
    load_weights,
    optimizer_from_flat,
    optimizer_to_flat,
    prefixed,
    save_weights,
    unprefixed,
)
from hil.learn.detector.data import NO_AUGMENT, Augment, SplitImages, batches
from hil.learn.detector.evaluate import evaluate, torch_predictor
from hil.learn.detector.loss import LossGains, YoloLoss
from hil.learn.detector.model import YoloV5, recalibrate_batchnorm
from hil.sim.camera import CLASS_NAMES

log = logging.getLogger(__name__)

#: Batches of un-augmented train images whose statistics an exported model's BatchNorms take (--init-weights
#: FILE.onnx): 256 images at the default batch size.
CALIBRATION_BATCHES = 16


def git_commit() -> str:
    """Current commit (short), with '+dirty' when the tree has changes; 'nogit' outside a checkout."""
    try:
        sha = subprocess.run(
            ["git", "rev-parse", "--short=7", "HEAD"], capture_output=True, text=True, check=True, timeout=10
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            check=True,
            timeout=10,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "nogit"
    return sha + ("+dirty" if dirty else "")


def seed_everything(seed: int) -> np.random.Generator:
    random.seed(seed)
    torch.manual_seed(seed)
    return np.random.default_rng(seed)


class ModelEma:
    """Exponential moving average of a model's weights and buffers (the reference's ModelEMA)."""

    def __init__(self, model: YoloV5, decay: float, tau: float) -> None:
        self.model = YoloV5(model.num_classes, model.anchors_px.view(3, -1).tolist())
        self.model.load_state_dict(model.state_dict())
        self.model.eval()
        for p in self.model.parameters():
            p.requires_grad_(False)
        self.decay, self.tau, self.updates = decay, tau, 0

    def update(self, model: nn.Module) -> None:
        self.updates += 1
        d = self.decay * (1 - math.exp(-self.updates / self.tau))
        with torch.no_grad():
            msd = model.state_dict()
            for k, v in self.model.state_dict().items():
                if v.dtype.is_floating_point:
                    v.mul_(d).add_(msd[k].detach(), alpha=1 - d)
                else:
                    v.copy_(msd[k])


def make_optimizer(model: nn.Module, args: TrainArgs) -> torch.optim.Optimizer:
    decay: list[nn.Parameter] = []
    no_decay: list[nn.Parameter] = []
    for mod in model.modules():
        for pname, p in mod.named_parameters(recurse=False):
            (decay if pname == "weight" and not isinstance(mod, nn.BatchNorm2d) else no_decay).append(p)
    groups = [{"params": no_decay, "weight_decay": 0.0}, {"params": decay, "weight_decay": args.weight_decay}]
    if args.optimizer == "sgd":
        return torch.optim.SGD(groups, lr=args.lr0, momentum=args.momentum, nesterov=True)
    if args.optimizer == "adam":
        return torch.optim.Adam(groups, lr=args.lr0, betas=(args.momentum, 0.999))
    raise ConfigError(f"--optimizer {args.optimizer!r}: expected 'sgd' or 'adam'")


def _validate(args: TrainArgs) -> None:
    if args.imgsz % 32 or args.imgsz < 64:
        raise ConfigError(f"--imgsz {args.imgsz}: expected a multiple of 32, at least 64")
    if args.batch_size < 1 or args.epochs < 1:
        raise ConfigError(f"--batch-size {args.batch_size} / --epochs {args.epochs}: expected >= 1")
    if args.box_loss not in ("ciou", "squared"):
        raise ConfigError(f"--box-loss {args.box_loss!r}: expected 'ciou' or 'squared'")


def _args_from_json(raw: dict[str, Any]) -> TrainArgs:
    raw = dict(raw)
    for k in ("data", "runs"):
        raw[k] = Path(raw[k])
    raw["init_weights"] = None if raw.get("init_weights") is None else Path(raw["init_weights"])
    raw["resume"] = None
    return TrainArgs(**raw)


def _args_to_json(args: TrainArgs) -> dict[str, Any]:
    d = asdict(args)
    for k in ("data", "runs", "resume", "init_weights"):
        d[k] = None if d[k] is None else str(d[k])
    return d


def train(args: TrainArgs) -> Path:
    """Train (or resume) a run; returns its directory."""
    # -- set-up: arguments, run directory, seeds
    resume_dir = args.resume
    if resume_dir is not None:
        cfg_path = resume_dir / "config.json"
        if not cfg_path.is_file():
            raise ConfigError(f"--resume {resume_dir}: no config.json there")
        cfg = json.loads(cfg_path.read_text())
        # How this process runs (threads, progress bar) is the command line's; what it computes is the run's.
        args = replace(_args_from_json(cfg["args"]), threads=args.threads, progress=args.progress)
        anchors = cfg["anchors_px"]
        run_dir = resume_dir
    _validate(args)
    torch.set_num_threads(args.threads)
    # OpenCV's own pool (augmentation, decoding) would otherwise take every core.
    cv2.setNumThreads(args.threads)
    rng = seed_everything(args.seed)
    train_split = SplitImages(args.data, "train")
    # The curves and best.safetensors are chosen on `val`; data written before it existed has only `test`.
    val_split = "val" if (args.data / "annotations" / "val.json").is_file() else "test"
    init_model: YoloV5 | None = None
    if resume_dir is None:
        commit = git_commit()
        run_dir = args.runs / f"{args.name}-s{args.seed}-{commit.replace('+', '_')}"
        run_dir.mkdir(parents=True, exist_ok=True)
        # -- anchors: the reference's auto-anchor check, k-means when the defaults do not cover the data
        if args.init_weights is not None:
            init_model, init_meta = load_model(args.init_weights)
            if list(init_meta["classes"]) != list(CLASS_NAMES):
                raise ConfigError(
                    f"--init-weights {args.init_weights}: classes {init_meta['classes']}, this bench's are "
                    f"{list(CLASS_NAMES)}"
                )
            anchors = init_model.anchors_px.view(3, -1).tolist()
            summary = f"taken from {args.init_weights}"
        else:
            report = fit_anchors(
                label_wh(args.data, "train", args.imgsz), seed=args.seed, refit=args.fit_anchors
            )
            anchors = report.anchors_px
            summary = report.summary()
        log.info("anchors: %s", summary)
        cfg = {
            "args": _args_to_json(args),
            "seed": args.seed,
            "git_commit": commit,
            "classes": list(CLASS_NAMES),
            "anchors_px": anchors,
            "anchor_report": summary,
            "train_images": len(train_split),
        }
        (run_dir / "config.json").write_text(json.dumps(cfg, indent=2))

    # -- model, loss, optimizer, EMA
    model = YoloV5(len(CLASS_NAMES), anchors)
    if init_model is not None:
        model.load_state_dict(init_model.state_dict())
        if args.init_weights is not None and args.init_weights.suffix == ".onnx":
            calib = batches(
                train_split, args.imgsz, args.batch_size, NO_AUGMENT, np.random.default_rng(args.seed)
            )
            n = recalibrate_batchnorm(model, (x for x, _ in itertools.islice(calib, CALIBRATION_BATCHES)))
            log.info("%d BatchNorms recalibrated on %d train batches", n, CALIBRATION_BATCHES)
    loss_fn = YoloLoss(model.anchors_px, len(CLASS_NAMES), args.imgsz, LossGains(), box_loss=args.box_loss)
    opt = make_optimizer(model, args)
    ema = ModelEma(model, args.ema_decay, args.ema_tau)
    batches_per_epoch = math.ceil(len(train_split) / args.batch_size)
    total = args.epochs * batches_per_epoch
    if args.max_batches:
        total = min(total, args.max_batches)
    step, start_epoch, best = 0, 0, -1.0
    curves: list[dict[str, float]] = []
    ckpt = run_dir / "last.safetensors"
    if resume_dir is not None and ckpt.is_file():
        tensors, meta = load_weights(ckpt)
        model.load_state_dict(unprefixed("model.", tensors))
        ema.model.load_state_dict(unprefixed("ema.", tensors))
        optimizer_from_flat(opt, tensors, meta["optimizer"])
        torch.set_rng_state(tensors["rng.torch"])
        rng.bit_generator.state = meta["numpy_rng"]
        step, start_epoch, best, ema.updates = meta["step"], meta["epoch"], meta["best"], meta["ema_updates"]
        curves = meta["curves"]
        log.info("resumed %s at epoch %d, batch %d", run_dir, start_epoch, step)

    def save_checkpoint(epoch: int, epoch_rng_state: Mapping[str, Any]) -> None:
        opt_t, opt_meta = optimizer_to_flat(opt)
        state = {
            **prefixed("model.", model.state_dict()),
            **prefixed("ema.", ema.model.state_dict()),
            **opt_t,
        }
        state["rng.torch"] = torch.get_rng_state()
        meta = {
            "step": step,
            "epoch": epoch,
            "best": best,
            "ema_updates": ema.updates,
            "optimizer": opt_meta,
            "numpy_rng": epoch_rng_state,
            "curves": curves,
        }
        save_weights(ckpt, state, meta)

    # -- the loop
    bar: Any = None
    if args.progress:
        from tqdm import tqdm

        bar = tqdm(total=total, initial=step, desc=run_dir.name, unit="batch")
    # The schedule spans the full epochs: max_batches only stops early, so a stopped run resumes exactly.
    lf = _cosine(args.lrf, args.epochs * batches_per_epoch)
    aug = Augment()
    epoch = start_epoch
    t_start = time.monotonic()
    while epoch < args.epochs and step < total:
        # The epoch's generator state is saved with each checkpoint: resuming replays the same order.
        epoch_state = rng.bit_generator.state
        model.train()
        sums = np.zeros(3)
        n_b = 0
        skip = step - epoch * batches_per_epoch
        for x, targets in batches(train_split, args.imgsz, args.batch_size, aug, rng, start=skip):
            _set_lr(opt, args, step, lf)
            preds = model(x)
            loss, parts = loss_fn(preds, targets)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            nn.utils.clip_grad_norm_(model.parameters(), 10.0)
            opt.step()
            ema.update(model)
            step += 1
            n_b += 1
            sums += parts.numpy()
            if bar is not None:
                bar.update(1)
                bar.set_postfix(
                    epoch=epoch, box=f"{parts[0]:.4f}", obj=f"{parts[1]:.4f}", cls=f"{parts[2]:.4f}"
                )
            if step % args.checkpoint_every == 0:
                save_checkpoint(epoch, epoch_state)
            if step >= total:
                break
        epoch_done = step - epoch * batches_per_epoch >= batches_per_epoch
        row: dict[str, float] = {"epoch": epoch, "step": step, "minutes": (time.monotonic() - t_start) / 60}
        for k, v in zip(("box", "obj", "cls"), sums / max(n_b, 1), strict=True):
            row[k] = float(v)
        if args.val_images:
            m = evaluate(torch_predictor(ema.model, args.imgsz), args.data, val_split, args.val_images)
            row["map50"], row["map50_95"] = m.map50, m.map50_95
            log.info("epoch %d: %s mAP50 %.3f mAP50-95 %.3f", epoch, val_split, m.map50, m.map50_95)
            if m.map50_95 > best:
                best = m.map50_95
                _save_model(
                    run_dir / "best.safetensors", ema.model, args, {"epoch": epoch, val_split: m.as_dict()}
                )
        curves.append(row)
        _write_curves(run_dir, curves)
        if epoch_done:
            epoch += 1
        save_checkpoint(epoch, rng.bit_generator.state if epoch_done else epoch_state)
    if bar is not None:
        bar.close()
    _save_model(run_dir / "final.safetensors", ema.model, args, {"step": step})
    if not (run_dir / "best.safetensors").exists():
        _save_model(run_dir / "best.safetensors", ema.model, args, {"step": step})
    return run_dir


def _cosine(lrf: float, total: int) -> Any:
    return lambda i: ((1 - math.cos(i * math.pi / max(total, 1))) / 2) * (lrf - 1) + 1


def _set_lr(opt: torch.optim.Optimizer, args: TrainArgs, step: int, lf: Any) -> None:
    for j, g in enumerate(opt.param_groups):
        target = args.lr0 * lf(step)
        if step < args.warmup_batches:
            frac = step / args.warmup_batches
            # The reference warms the bias group down from 0.1 and the rest up from 0.
            start = 0.1 if j == 0 and args.optimizer == "sgd" else 0.0
            g["lr"] = start + (target - start) * frac
            if args.optimizer == "sgd":
                g["momentum"] = 0.8 + (args.momentum - 0.8) * frac
        else:
            g["lr"] = target
            if args.optimizer == "sgd":
                g["momentum"] = args.momentum


def _save_model(path: Path, model: YoloV5, args: TrainArgs, info: dict[str, Any]) -> None:
    meta = {
        "classes": list(CLASS_NAMES),
        "imgsz": args.imgsz,
        "anchors_px": model.anchors_px.view(3, -1).tolist(),
        "depth": 0.33,
        "width": 0.25,
        **info,
    }
    save_weights(path, dict(model.state_dict()), meta)


def load_model(path: Path) -> tuple[YoloV5, dict[str, Any]]:
    """A YoloV5 built from a weights file written by training (safetensors, never pickle) or exported (.onnx).

    An exported file's BatchNorms are folded (identity statistics); `train` recalibrates them before it
    fine-tunes such a model (`model.recalibrate_batchnorm`).
    """
    if path.suffix == ".onnx":
        from hil.learn.detector.export import onnx_metadata, torch_from_onnx

        model = torch_from_onnx(path)
        return model, onnx_metadata(path)
    tensors, meta = load_weights(path)
    if "anchors_px" not in meta or "classes" not in meta:
        raise ConfigError(f"{path}: not detector weights (no anchors_px/classes in its metadata)")
    model = YoloV5(len(meta["classes"]), meta["anchors_px"], meta.get("depth", 0.33), meta.get("width", 0.25))
    try:
        model.load_state_dict(tensors)
    except RuntimeError as exc:
        raise ConfigError(f"{path}: weights do not fit the model ({str(exc).splitlines()[0]})") from None
    model.eval()
    return model, meta


def _write_curves(run_dir: Path, curves: list[dict[str, float]]) -> None:
    keys = sorted({k for row in curves for k in row})
    with (run_dir / "curves.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(curves)
    try:
        with warnings.catch_warnings():
            # matplotlib's font set-up trips pyparsing deprecation warnings: not ours to fix.
            warnings.simplefilter("ignore", DeprecationWarning)
            import matplotlib

            matplotlib.use("Agg")
            import matplotlib.pyplot as plt
    except ImportError:
        return
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    ep = [r["epoch"] for r in curves]
    for k in ("box", "obj", "cls"):
        a1.plot(ep, [r[k] for r in curves], label=k)
    a1.set_xlabel("epoch")
    a1.set_title("train loss parts")
    a1.legend()
    if curves and "map50" in curves[0]:
        a2.plot(ep, [r["map50"] for r in curves], label="mAP50")
        a2.plot(ep, [r["map50_95"] for r in curves], label="mAP50-95")
        a2.set_xlabel("epoch")
        a2.set_title("validation split (val, or test in older data)")
        a2.legend()
    fig.tight_layout()
    fig.savefig(run_dir / "curves.png", dpi=80)
    plt.close(fig)
