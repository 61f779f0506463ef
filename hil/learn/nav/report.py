"""`hil nav-report`: success and extra distance curves of every run, like the paper's Figs. 4 and 5.

Runs are grouped by (preset, algorithm, tag); a group's curve is the mean over its seeds at each
evaluation step, with the min-max band of the seeds. Classical baselines (one evaluation, no training)
are flat lines. Figures: success rate vs env steps for the algorithms (Fig. 5), Layered-RSAC's prior
std sweep (runs tagged sigma<value>, Fig. 4), and the extra distance ratio vs env steps. Tables: final
success, extra distance ratio, first env step at the aimed success rate (per seed and mean), run count.
"""

from __future__ import annotations

import json
import math
import warnings
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from hil.errors import ConfigError
from hil.learn.nav.evaluate import TERMINAL_KEY
from hil.learn.nav.runs import read_curves

CLASSICAL = ("prior", "planner")
F64 = npt.NDArray[np.float64]


PAPER_LOSS = "paper loss"
"""The tag an untagged Layered-RSAC run gets when it trained without the smoothness term (rsac.py): the
runs from before the term existed record no smooth_* weights, and the term has been the default since."""


def _group_key(run: Path, cfg: dict[str, Any]) -> tuple[str, str, str]:
    args = cfg.get("args", {})
    args = args if isinstance(args, dict) else {}
    preset = cfg.get("preset", {}).get("name", "?")
    algo, tag = str(cfg.get("algo", "?")), str(args.get("tag", ""))
    smooth = (float(args.get("smooth_approach", 0.0)), float(args.get("smooth_evade", 0.0)))
    if algo == "layered-rsac" and not tag and smooth == (0.0, 0.0):
        tag = PAPER_LOSS
    return preset, algo, tag


def collect(root: Path) -> dict[tuple[str, str, str], list[dict[str, Any]]]:
    """Every run under root with a curves.csv, grouped by (preset, algo, tag)."""
    groups: dict[tuple[str, str, str], list[dict[str, Any]]] = defaultdict(list)
    for cfg_path in sorted(root.glob("*/config.json")):
        run = cfg_path.parent
        if not (run / "curves.csv").is_file():
            continue
        cfg = json.loads(cfg_path.read_text())
        rows = read_curves(run / "curves.csv")
        if rows:
            groups[_group_key(run, cfg)].append({"run": run, "config": cfg, "rows": rows})
    return dict(groups)


def steps_to(rows: list[dict[str, float]], aim: float) -> float:
    """First evaluated env step with success >= aim (NaN if never)."""
    for r in rows:
        if r["success_rate"] >= aim:
            return r["env_steps"]
    return float("nan")


def _curve(runs: list[dict[str, Any]], key: str) -> tuple[F64, F64, F64, F64]:
    """Steps common to every seed and the mean / min / max of `key` there."""
    steps = sorted(set.intersection(*(set(r["env_steps"] for r in run["rows"]) for run in runs)))
    vals = np.array(
        [[next(r[key] for r in run["rows"] if r["env_steps"] == s) for s in steps] for run in runs]
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a step where no seed succeeded has no ratio
        return np.array(steps), np.nanmean(vals, 0), np.nanmin(vals, 0), np.nanmax(vals, 0)


def _nanmean(values: list[float]) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return float(np.mean(finite)) if finite else float("nan")


def _label(algo: str, tag: str) -> str:
    return f"{algo} ({tag})" if tag else algo


# Curves without the TERMINAL_KEY column were evaluated before paths ended where they enter the goal circle.
OLD_PATHS_NOTE = (
    "\\* evaluated when a successful path was measured to its closest approach to the goal, not to where it"
    " enters the C circle: the extra distance ratios are high by up to C / straight (some 0.03 on `paper`);"
    " `hil nav-eval --run DIR` re-measures a run's final policy."
)


def summarise(groups: dict[tuple[str, str, str], list[dict[str, Any]]], aim: float) -> list[dict[str, Any]]:
    out = []
    for (preset, algo, tag), runs in sorted(groups.items()):
        finals = [run["rows"][-1] for run in runs]
        to_aim = [steps_to(run["rows"], aim) for run in runs]
        # Seeds may have run to different budgets: compare them at the last step they all reached.
        common = max(set.intersection(*(set(r["env_steps"] for r in run["rows"]) for run in runs)))
        at = [next(r for r in run["rows"] if r["env_steps"] == common) for run in runs]
        out.append(
            {
                "preset": preset,
                "algo": algo,
                "tag": tag,
                "seeds": len(runs),
                "final_env_steps": [f["env_steps"] for f in finals],
                "final_success": float(np.mean([f["success_rate"] for f in finals])),
                "final_success_per_seed": [f["success_rate"] for f in finals],
                "final_extra_ratio": _nanmean([f["extra_distance_ratio"] for f in finals]),
                "best_success": float(np.mean([max(r["success_rate"] for r in run["rows"]) for run in runs])),
                f"steps_to_{aim:g}": to_aim,
                "common_env_steps": common,
                "success_at_common_per_seed": [r["success_rate"] for r in at],
                "extra_ratio_at_common_per_seed": [r["extra_distance_ratio"] for r in at],
                "episodes_per_eval": int(finals[0]["episodes"]),
                "closest_approach_paths": any(TERMINAL_KEY not in f for f in finals),
            }
        )
    return out


def _plot(
    groups: dict[tuple[str, str, str], list[dict[str, Any]]],
    preset: str,
    key: str,
    pick: Any,
    title: str,
    path: Path,
    by_prior: bool = False,
) -> bool:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    chosen = {k: v for k, v in groups.items() if k[0] == preset and pick(k)}
    if not chosen:
        return False
    xmax = max(max(r["env_steps"] for r in run["rows"]) for runs in chosen.values() for run in runs) or 1.0
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for k, ((_, algo, tag), runs) in enumerate(sorted(chosen.items())):
        steps, mean, lo, hi = _curve(runs, key)
        if by_prior:  # the sweep's lines are told apart by their prior std
            std = runs[0]["config"].get("args", {}).get("prior_std0")
            name = f"sigma_0 {std:g}" if isinstance(std, int | float) else _label(algo, tag)
        else:
            name = _label(algo, tag)
        label = f"{name} (n={len(runs)})"
        color = f"C{k % 10}"
        if algo in CLASSICAL or len(steps) == 1:
            ax.hlines(mean[0], 0, xmax, linestyles="--", label=label, colors=color)
            continue
        ax.plot(steps, mean, label=label, color=color)
        if len(runs) > 1:
            ax.fill_between(steps, lo, hi, alpha=0.2, color=color)
    ax.set_xlabel("environment steps")
    ax.set_ylabel(key.replace("_", " "))
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def write_report(root: Path, out: Path, *, aim_success: float = 0.9) -> Path:
    if not root.is_dir():
        raise ConfigError(f"nav-report --runs {root}: no such directory")
    groups = collect(root)
    if not groups:
        raise ConfigError(f"nav-report --runs {root}: no run directories with curves.csv")
    out.mkdir(parents=True, exist_ok=True)
    table = summarise(groups, aim_success)
    (out / "metrics.json").write_text(json.dumps(table, indent=2, default=str) + "\n")
    lines = [
        "# Navigation report",
        "",
        f"Runs under `{root}`; steps to {aim_success:.0%} success per seed.",
        "",
    ]
    lines += [
        "Success and extra distance ratio at the last evaluation every seed of a group reached (mean, then",
        "each seed); the last column is where each seed's run ended.",
        "",
        "| preset | algorithm | seeds | at env steps | success (mean; per seed) | extra distance ratio "
        f"(mean; per seed) | best success | env steps to {aim_success:.0%} | final env steps |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for t in table:
        to = ", ".join(
            "never" if not math.isfinite(s) else f"{s:,.0f}" for s in t[f"steps_to_{aim_success:g}"]
        )
        succ, extra = t["success_at_common_per_seed"], t["extra_ratio_at_common_per_seed"]
        cells = [
            t["preset"],
            _label(t["algo"], t["tag"]) + (" \\*" if t["closest_approach_paths"] else ""),
            str(t["seeds"]),
            f"{t['common_env_steps']:,.0f}",
            f"{np.mean(succ):.3f}; {', '.join(f'{v:.3f}' for v in succ)}",
            f"{_nanmean(extra):.3f}; {', '.join(f'{v:.3f}' for v in extra)}",
            f"{t['best_success']:.3f}",
            to,
            ", ".join(f"{s:,.0f}" for s in t["final_env_steps"]),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    if any(t["closest_approach_paths"] for t in table):
        lines += [OLD_PATHS_NOTE, ""]
    for preset in sorted({k[0] for k in groups}):

        def algos(k: tuple[str, str, str]) -> bool:
            return not k[2].startswith("sigma")

        def sweep(k: tuple[str, str, str]) -> bool:
            return k[1] == "layered-rsac" and (k[2].startswith("sigma") or k[2] in ("", PAPER_LOSS))

        figs = [
            (
                "success_rate",
                algos,
                f"{preset}: success rate on held-out maps (like Fig. 5)",
                f"{preset}_success.png",
            ),
            (
                "success_rate",
                sweep,
                f"{preset}: Layered-RSAC, prior std sweep (like Fig. 4)",
                f"{preset}_prior_sweep.png",
            ),
            (
                "extra_distance_ratio",
                algos,
                f"{preset}: extra distance ratio (successful episodes)",
                f"{preset}_extra.png",
            ),
        ]
        for key, pick, title, name in figs:
            if _plot(groups, preset, key, pick, title, out / name, by_prior=pick is sweep):
                lines += [f"![{title}]({name})", ""]
    (out / "report.md").write_text("\n".join(lines))
    return out / "report.md"
