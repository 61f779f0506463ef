"""`hil detector ...`: dataset, train, eval and export sub-commands (wired in by hil/cli.py via register)."""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import logging
import typing
from pathlib import Path

from hil.errors import ConfigError

log = logging.getLogger(__name__)

EXIT_OK = 0
DEFAULT_DATA = Path("runs/detector/data")


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add `detector` and its sub-commands to the hil parser; each sets func(args) -> exit code."""
    det = subparsers.add_parser("detector", help="the YOLOv5 detector: dataset, train, eval, export")
    sub = det.add_subparsers(dest="detector_command", required=True)

    ds = sub.add_parser("dataset", help="render train/test/val/hard splits (YOLO txt + COCO json)")
    ds.add_argument("--out", type=Path, default=DEFAULT_DATA, help=f"dataset root (default {DEFAULT_DATA})")
    ds.add_argument("--splits", nargs="+", default=["train", "test", "val", "hard"], help="splits to write")
    ds.add_argument("--train-count", type=int, default=None, help="images in train (default the split's)")
    ds.add_argument("--test-count", type=int, default=None, help="images in test (default the split's)")
    ds.add_argument("--hard-count", type=int, default=None, help="images in hard (default the split's)")
    ds.set_defaults(func=_cmd_dataset)

    tr = sub.add_parser("train", help="train a detector (run directory with config, curves, weights)")
    _add_train_args(tr)
    tr.set_defaults(func=_cmd_train)

    ev = sub.add_parser("eval", help="mAP50 and mAP50-95 per split and class (pycocotools)")
    ev.add_argument("model", type=Path, help="weights (.safetensors) or an exported .onnx")
    ev.add_argument("--data", type=Path, default=DEFAULT_DATA, help="dataset root")
    ev.add_argument("--splits", nargs="+", default=["test", "hard"], help="splits to score")
    ev.add_argument("--imgsz", type=int, default=320, help="input size (default 320)")
    ev.add_argument("--max-images", type=int, default=None, help="score only the first N images")
    ev.add_argument("--json", type=Path, default=None, help="also write the metrics to this file")
    ev.set_defaults(func=_cmd_eval)

    ex = sub.add_parser("export", help="export weights to ONNX (fp16 weights, fp32 compute) with a sha256")
    ex.add_argument("weights", type=Path, help="weights written by training (.safetensors)")
    ex.add_argument("--out", type=Path, required=True, help="output .onnx path (writes PATH.sha256 beside)")
    ex.add_argument("--imgsz", type=int, default=320, help="input size (default 320)")
    ex.add_argument("--fp32", action="store_true", help="keep fp32 weights (about twice the size)")
    ex.set_defaults(func=_cmd_export)


def _add_train_args(p: argparse.ArgumentParser) -> None:
    from hil.learn.detector.args import TrainArgs

    hints = typing.get_type_hints(TrainArgs)
    docs = _field_docs(TrainArgs)
    for f in dataclasses.fields(TrainArgs):
        if f.name == "extra":
            continue
        flag = "--" + f.name.replace("_", "-")
        default = f.default
        kind = hints[f.name]
        if kind is bool:
            p.add_argument(
                flag, action=argparse.BooleanOptionalAction, default=default, help=docs.get(f.name)
            )
        elif f.name in ("resume", "init_weights"):
            p.add_argument(flag, type=Path, default=None, help=docs.get(f.name))
        else:
            conv = Path if kind is Path else kind
            p.add_argument(
                flag, type=conv, default=default, help=f"{docs.get(f.name, '')} (default {default})"
            )


def _field_docs(cls: type) -> dict[str, str]:
    """The docstring under each dataclass field (kept in the source, read back for --help)."""
    import ast
    import inspect

    tree = ast.parse(inspect.getsource(cls))
    body = tree.body[0].body  # type: ignore[attr-defined]
    docs: dict[str, str] = {}
    for a, b in itertools.pairwise(body):
        if (
            isinstance(a, ast.AnnAssign)
            and isinstance(a.target, ast.Name)
            and isinstance(b, ast.Expr)
            and isinstance(b.value, ast.Constant)
            and isinstance(b.value.value, str)
        ):
            docs[a.target.id] = b.value.value.strip()
    return docs


def _cmd_dataset(args: argparse.Namespace) -> int:
    from hil.learn.detector.dataset import split_with_count, write_dataset

    counts = {"train": args.train_count, "test": args.test_count, "hard": args.hard_count}
    specs = [split_with_count(name, counts.get(name)) for name in args.splits]
    summary = write_dataset(args.out, specs, progress=True)
    for name, s in summary["splits"].items():
        log.info("%s: %d images, %d objects %s", name, s["images"], s["objects"], s["per_class"])
    return EXIT_OK


def _cmd_train(args: argparse.Namespace) -> int:
    from hil.learn.detector.args import TrainArgs
    from hil.learn.detector.train import train

    kwargs = {f.name: getattr(args, f.name) for f in dataclasses.fields(TrainArgs) if f.name != "extra"}
    run_dir = train(TrainArgs(**kwargs))
    log.info("run directory: %s", run_dir)
    return EXIT_OK


def _cmd_eval(args: argparse.Namespace) -> int:
    from hil.learn.detector.evaluate import evaluate, onnx_predictor, torch_predictor

    if args.model.suffix == ".onnx":
        predictor = onnx_predictor(args.model, args.imgsz)
    else:
        from hil.learn.detector.train import load_model

        model, _ = load_model(args.model)
        predictor = torch_predictor(model, args.imgsz)
    results = {}
    for split in args.splits:
        m = evaluate(predictor, args.data, split, args.max_images, progress=True)
        results[split] = m.as_dict()
        log.info(
            "%s (%d images, %d objects): mAP50 %.3f, mAP50-95 %.3f",
            split,
            m.images,
            m.objects,
            m.map50,
            m.map50_95,
        )
        for name, (ap50, ap) in m.per_class.items():
            log.info("  %-16s AP50 %.3f  AP50-95 %.3f", name, ap50, ap)
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=2))
    return EXIT_OK


def _cmd_export(args: argparse.Namespace) -> int:
    from hil.learn.detector.export import export_onnx

    digest = export_onnx(args.weights, args.out, args.imgsz, fp16_weights=not args.fp32)
    log.info("wrote %s (sha256 %s)", args.out, digest)
    return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry (python -m hil.learn.detector.cli) until hil/cli.py registers the group."""
    parser = argparse.ArgumentParser(prog="hil")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args))
    except ConfigError as exc:
        log.error("%s", exc)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
