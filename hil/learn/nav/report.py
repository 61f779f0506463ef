"""`hil nav-report`: success and extra distance curves of every run, like the paper's Figs. 4 and 5.

Runs are grouped by (preset, algorithm, tag); a group's curve is the mean over its seeds at each
evaluation step, with the min-max band of the seeds. Classical baselines (one evaluation, no training)
are flat lines. Figures: success rate vs env steps for the algorithms (Fig. 5), Layered-RSAC's prior
std sweep (runs tagged sigma<value>, Fig. 4), and the extra distance ratio vs env steps. Tables: final
success, extra distance ratio, first env step at the aimed success rate (per seed and mean), run count.

Comparisons. A results directory gathers many variants; drawn together they hide the comparison that
matters. A comparisons file (JSON, `--comparisons FILE`) names the groups that were run on the same
environment, reward and budget, one figure pair (success, extra distance) and one table each:

    [{"preset": "paper", "name": "excess20", "title": "reward excess20, 250,000 env steps",
      "groups": ["layered-rsac (excess20wide)", "sac (excess20)", "ddpg (excess20)", "planner"],
      "about": "optional paragraph printed above the table"}]

A group is named as the report's table names it: `algo` or `algo (tag)`. Without a file, each preset
gets one comparison of every group but the sigma sweep.
"""

from __future__ import annotations

import json
import math
import warnings
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from hil.errors import ConfigError
from hil.learn.nav.evaluate import TERMINAL_KEY
from hil.learn.nav.runs import read_curves

CLASSICAL = ("prior", "planner")
F64 = npt.NDArray[np.float64]
Groups = dict[tuple[str, str, str], list[dict[str, Any]]]
"""Runs by (preset, algorithm, tag): each a dict of run directory, config and curve rows."""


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


def collect(root: Path) -> Groups:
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


def summarise(groups: Groups, aim: float) -> list[dict[str, Any]]:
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
                "final_extra_ratio_per_seed": [f["extra_distance_ratio"] for f in finals],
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


@dataclass(frozen=True)
class Comparison:
    """Groups trained on the same environment, reward and budget, drawn and tabled together."""

    preset: str
    name: str
    title: str
    groups: tuple[str, ...]
    about: str = ""


def read_comparisons(path: Path, groups: Groups) -> list[Comparison]:
    """The comparisons file, checked against the groups found: every error names the file and entry."""
    where = f"nav-report --comparisons {path}"
    try:
        raw = json.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{where}: no such file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{where}: not JSON ({exc})") from None
    if not isinstance(raw, list) or not raw:
        raise ConfigError(f"{where}: expected a non-empty list of comparisons")
    out: list[Comparison] = []
    names: set[tuple[str, str]] = set()
    for i, entry in enumerate(raw):
        at = f"{where}, entry {i}"
        if not isinstance(entry, dict):
            raise ConfigError(f"{at}: expected an object, got {type(entry).__name__}")
        unknown = set(entry) - {"preset", "name", "title", "groups", "about"}
        if unknown:
            raise ConfigError(f"{at}: unknown keys {sorted(unknown)}")
        for key in ("preset", "name", "title"):
            if not isinstance(entry.get(key), str) or not entry[key]:
                raise ConfigError(f"{at}: '{key}' must be a non-empty string")
        preset, name = entry["preset"], entry["name"]
        if not name.replace("-", "").replace("_", "").isalnum():
            raise ConfigError(f"{at}: name {name!r} must be letters, digits, '-' or '_' (it names files)")
        if (preset, name) in names:
            raise ConfigError(f"{at}: comparison {preset}/{name} given twice")
        names.add((preset, name))
        labels = entry.get("groups")
        if not isinstance(labels, list) or not labels or not all(isinstance(g, str) for g in labels):
            raise ConfigError(f"{at} ({name}): 'groups' must be a non-empty list of group names")
        known = {_label(a, t) for (p, a, t) in groups if p == preset}
        missing = [g for g in labels if g not in known]
        if missing:
            raise ConfigError(
                f"{at} ({name}): no runs for {missing} on preset {preset!r}; groups found: {sorted(known)}"
            )
        about = entry.get("about", "")
        if not isinstance(about, str):
            raise ConfigError(f"{at} ({name}): 'about' must be a string")
        out.append(Comparison(preset, name, entry["title"], tuple(labels), about))
    return out


def _default_comparisons(groups: Groups) -> list[Comparison]:
    out = []
    for preset in sorted({k[0] for k in groups}):
        labels = tuple(
            _label(a, t) for (p, a, t) in sorted(groups) if p == preset and not t.startswith("sigma")
        )
        if labels:
            out.append(Comparison(preset, "", "algorithms", labels))
    return out


def _steps_to_text(seeds: list[float], finals: list[float]) -> str:
    """Mean env steps to the aim over seeds; a seed that never got there counts as its budget, as a bound."""
    if all(math.isfinite(s) for s in seeds):
        return f"{np.mean(seeds):,.0f}"
    return f"> {np.mean([s if math.isfinite(s) else f for s, f in zip(seeds, finals, strict=True)]):,.0f}"


def _plot(
    groups: Groups,
    keys: list[tuple[str, str, str]],
    key: str,
    title: str,
    path: Path,
    by_prior: bool = False,
) -> bool:
    """One line per group in `keys` order: the seeds' mean where they all were evaluated, their min-max
    band, and each seed thinly over its whole run (seeds stopped at different budgets stay visible)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not keys:
        return False
    xmax = max(max(r["env_steps"] for r in run["rows"]) for k in keys for run in groups[k]) or 1.0
    many = len(keys) > 8  # a legend that would cover the curves goes beside them
    fig, ax = plt.subplots(figsize=(10, 4.6) if many else (7, 4.2))
    for k, (_, algo, tag) in enumerate(keys):
        runs = groups[(_, algo, tag)]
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
            for run in runs:
                ax.plot(
                    [r["env_steps"] for r in run["rows"]],
                    [r[key] for r in run["rows"]],
                    color=color,
                    linewidth=0.6,
                    alpha=0.5,
                )
    ax.set_xlabel("environment steps")
    ax.set_ylabel(key.replace("_", " "))
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    if many:
        ax.legend(fontsize=6, loc="center left", bbox_to_anchor=(1.01, 0.5))
    else:
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def _comparison_table(cmp: Comparison, table: list[dict[str, Any]], aim: float) -> list[str]:
    by_label = {_label(t["algo"], t["tag"]): t for t in table if t["preset"] == cmp.preset}
    lines = [
        f"| algorithm | seeds | env steps to {aim:.0%} (per seed) | mean | success at the last evaluation "
        "(per seed) | extra distance ratio there (per seed) | last evaluation at env steps |",
        "|---|---|---|---|---|---|---|",
    ]
    for label in cmp.groups:
        t = by_label[label]
        to, finals = t[f"steps_to_{aim:g}"], t["final_env_steps"]
        trained = t["algo"] not in CLASSICAL
        cells = [
            label + (" \\*" if t["closest_approach_paths"] else ""),
            str(t["seeds"]),
            ", ".join("never" if not math.isfinite(s) else f"{s:,.0f}" for s in to) if trained else "-",
            _steps_to_text(to, finals) if trained else "-",
            ", ".join(f"{v:.3f}" for v in t["final_success_per_seed"]),
            ", ".join(f"{v:.3f}" for v in t["final_extra_ratio_per_seed"]),
            ", ".join(f"{s:,.0f}" for s in finals) if trained else "-",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    flagged = any(by_label[label]["closest_approach_paths"] for label in cmp.groups)
    return lines + (["", OLD_PATHS_NOTE] if flagged else []) + [""]


def write_report(root: Path, out: Path, *, aim_success: float = 0.9, comparisons: Path | None = None) -> Path:
    if not root.is_dir():
        raise ConfigError(f"nav-report --runs {root}: no such directory")
    groups = collect(root)
    if not groups:
        raise ConfigError(f"nav-report --runs {root}: no run directories with curves.csv")
    chosen = read_comparisons(comparisons, groups) if comparisons else _default_comparisons(groups)
    out.mkdir(parents=True, exist_ok=True)
    table = summarise(groups, aim_success)
    (out / "metrics.json").write_text(json.dumps(table, indent=2, default=str) + "\n")
    lines = [
        "# Navigation report",
        "",
        f"Runs under `{root}`; steps to {aim_success:.0%} success per seed.",
        "",
    ]
    for cmp in chosen:
        stem = f"{cmp.preset}_{cmp.name}" if cmp.name else cmp.preset
        by_label = {_label(a, t): (p, a, t) for (p, a, t) in groups if p == cmp.preset}
        keys = [by_label[g] for g in cmp.groups]

        if cmp.name:
            lines += [f"## {cmp.preset}: {cmp.title}", ""]
            if cmp.about:
                lines += [cmp.about, ""]
            lines += _comparison_table(cmp, table, aim_success)
        for key, what, name in (
            ("success_rate", "success rate on held-out maps (like Fig. 5)", f"{stem}_success.png"),
            ("extra_distance_ratio", "extra distance ratio (successful episodes)", f"{stem}_extra.png"),
        ):
            title = f"{cmp.preset}, {cmp.title}:\n{what}"
            if _plot(groups, keys, key, title, out / name):
                lines += [f"![{title.replace(chr(10), ' ')}]({name})", ""]
    lines += [
        "## Every run",
        "",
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
        sweep = [
            (p, a, t)
            for (p, a, t) in sorted(groups)
            if p == preset and a == "layered-rsac" and (t.startswith("sigma") or t in ("", PAPER_LOSS))
        ]
        title = f"{preset}: Layered-RSAC, prior std sweep (like Fig. 4)"
        if _plot(groups, sweep, "success_rate", title, out / f"{preset}_prior_sweep.png", by_prior=True):
            lines += [f"![{title}]({preset}_prior_sweep.png)", ""]
    (out / "report.md").write_text("\n".join(lines))
    return out / "report.md"
