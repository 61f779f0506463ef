"""The untrained baselines as runs: the Prior-Policy alone and the classical planner tuned on its own maps."""

from __future__ import annotations

import json
import time
from pathlib import Path

from hil.learn.nav.evaluate import evaluate
from hil.learn.nav.maps import eval_seeds
from hil.learn.nav.planner import PRIOR, FieldPolicy, load_field_params, save_field_params, tune_planner
from hil.learn.nav.presets import NavPreset
from hil.learn.nav.presets import preset as get_preset
from hil.learn.nav.runs import ROOT, RunDir

#: The committed planner gains, one file per preset (written by `hil train planner --preset P`).
MODELS = Path(__file__).resolve().parents[3] / "models" / "policy"


def planner_params_path(preset_name: str) -> Path:
    return MODELS / f"planner_{preset_name}.json"


def classical_policy(algo: str, p: NavPreset, params_path: Path | None = None) -> FieldPolicy:
    if algo == "prior":
        return FieldPolicy(p.obs_spec, PRIOR)
    return FieldPolicy(p.obs_spec, load_field_params(params_path or planner_params_path(p.name), p.name))


def run_classical(
    algo: str,
    preset_name: str,
    *,
    seed: int = 1,
    run_root: Path | None = None,
    eval_maps: int = 200,
    tune_maps: int = 200,
    candidates: int = 60,
) -> Path:
    """Tune (planner only, on maps.TUNE_SEED_BASE maps), then evaluate once on the held-out maps.

    No training: curves.csv has one row at env step 0, drawn as a flat line in the reports.
    """
    p = get_preset(preset_name)
    config = {
        "algo": algo,
        "preset": p.to_dict(),
        "eval_maps": eval_maps,
        "tune_maps": tune_maps,
        "candidates": candidates,
    }
    run, _ = RunDir.find_or_create(run_root or ROOT, algo, preset_name, seed, "", config)
    t0 = time.perf_counter()
    if algo == "planner":
        best, trials = tune_planner(p, maps=tune_maps, candidates=candidates, seed=seed)
        save_field_params(
            run.path / "planner.json",
            best,
            {"preset": preset_name, "tuned_on": f"{tune_maps} maps from seed 2e9", "seed": seed},
        )
        (run.path / "tuning.json").write_text(
            json.dumps([{"params": fp.to_dict(), **res} for fp, res in trials], indent=1) + "\n"
        )
        policy = FieldPolicy(p.obs_spec, best)
    else:
        policy = FieldPolicy(p.obs_spec, PRIOR)
    res = evaluate(policy, p, eval_seeds(eval_maps))
    run.truncate_curves(-1)
    run.append_curve({**res.summary(), "env_steps": 0, "wall_s": time.perf_counter() - t0, "updates": 0})
    (run.path / "episodes.json").write_text(
        json.dumps({"seeds": res.seeds, "success": res.success, "extra_ratio": res.extra_ratio}) + "\n"
    )
    return run.path
