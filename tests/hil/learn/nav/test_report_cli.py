"""The CLI trains through `register`'s commands, and nav-report draws the figures from run directories."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from hil.errors import ConfigError
from hil.learn.nav.cli import main, register
from hil.learn.nav.report import OLD_PATHS_NOTE, write_report


def test_register_adds_train_nav_eval_and_nav_report():
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["train", "layered-rsac", "--preset", "quad", "--seed", "4", "--steps", "100"])
    assert (args.algo, args.preset, args.seed, args.steps) == ("layered-rsac", "quad", 4, 100)
    assert callable(args.func)
    assert callable(parser.parse_args(["nav-report"]).func)
    with pytest.raises(SystemExit):
        parser.parse_args(["train", "ppo"])


def test_a_tiny_cli_run_then_a_report(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    root = tmp_path / "runs"
    tiny = [
        "--set",
        "workers=3",
        "--set",
        "eval_every=90",
        "--set",
        "eval_maps=3",
        "--set",
        "learning_starts=60",
    ]
    tiny += ["--set", "hidden=8", "--set", "head=8", "--set", "batch=2", "--set", "replay_size=300"]
    tiny += ["--set", "burn_in=2", "--set", "train_len=2", "--set", "updates_per_step=1"]
    for seed in ("1", "2"):
        rc = main(
            [
                "train",
                "layered-rsac",
                "--preset",
                "quad",
                "--seed",
                seed,
                "--steps",
                "180",
                "--run-root",
                str(root),
                "--no-progress",
                *tiny,
            ]
        )
        assert rc == 0
    rc = main(
        [
            "train",
            "layered-rsac",
            "--preset",
            "quad",
            "--seed",
            "1",
            "--steps",
            "90",
            "--run-root",
            str(root),
            "--no-progress",
            "--prior-std0",
            "0.45",
            "--tag",
            "sigma0.45",
            *tiny,
        ]
    )
    assert rc == 0
    assert main(["train", "prior", "--preset", "quad", "--run-root", str(root), "--eval-maps", "3"]) == 0
    assert main(["nav-eval", "--algo", "prior", "--preset", "quad", "--maps", "3"]) == 0
    out = capsys.readouterr().out
    assert '"success_rate"' in out
    run = next(root.glob("layered-rsac_quad_s1_*"))
    sha, name = (run / "policy.sha256").read_text().splitlines()[0].split()
    assert (
        main(["nav-eval", "--policy", str(run / name), "--sha256", sha, "--preset", "quad", "--maps", "3"])
        == 0
    )
    report = write_report(root, tmp_path / "report")
    text = report.read_text()
    assert "layered-rsac" in text and "prior" in text and "sigma0.45" in text
    assert (tmp_path / "report" / "quad_success.png").stat().st_size > 1000
    assert (tmp_path / "report" / "quad_prior_sweep.png").is_file()
    metrics = json.loads((tmp_path / "report" / "metrics.json").read_text())
    group = next(m for m in metrics if m["algo"] == "layered-rsac" and m["tag"] == "")
    assert group["seeds"] == 2
    assert not group["closest_approach_paths"] and OLD_PATHS_NOTE not in text
    # Curves from before paths ended at the goal circle (no terminal column) are marked as such.
    prior_run = next(root.glob("prior_quad_*"))
    rows = (prior_run / "curves.csv").read_text().splitlines()
    header = rows[0].split(",")
    col = header.index("extra_distance_ratio_terminal")
    (prior_run / "curves.csv").write_text(
        "\n".join(",".join(c for i, c in enumerate(r.split(",")) if i != col) for r in rows) + "\n"
    )
    text = write_report(root, tmp_path / "report").read_text()
    assert "| prior \\* |" in text and OLD_PATHS_NOTE in text


def test_bad_arguments_are_config_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    assert main(["train", "rsac", "--set", "nonsense=1", "--run-root", str(tmp_path)]) == 2
    # A misspelt switch or number is refused, never read as False or a crash.
    assert main(["train", "layered-rsac", "--set", "prior_kl=tru", "--run-root", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "--set 'prior_kl=tru': 'tru' is not a true or false (the type of prior_kl)" in err
    assert main(["train", "layered-rsac", "--set", "lr=fast", "--run-root", str(tmp_path)]) == 2
    assert "--set 'lr=fast': 'fast' is not a float (the type of lr)" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())
    assert main(["nav-eval", "--preset", "quad"]) == 2
    with pytest.raises(ConfigError, match="no such directory"):
        write_report(tmp_path / "absent", tmp_path / "out")


def test_the_sweep_grid_covers_algorithms_seeds_and_prior_stds(tmp_path: Path):
    from hil.learn.nav.sweep import grid, run_jobs

    jobs = grid(["layered-rsac", "sac", "planner"], [1, 2, 3], "paper", 1000, [0.15, 0.45])
    assert len(jobs) == 3 + 3 + 1 + 2
    assert jobs[-1].argv(tmp_path)[-4:] == ["--prior-std0", "0.45", "--tag", "sigma0.45"]
    codes = run_jobs(grid(["prior"], [1], "quad", 0, []), tmp_path, parallel=1)
    assert codes == [0] and next(tmp_path.glob("prior_quad_s1_*/curves.csv")).is_file()


def test_a_reward_experiment_is_trained_on_the_changed_reward_and_recorded(tmp_path: Path) -> None:
    tiny = [
        "--set",
        "workers=2",
        "--set",
        "eval_every=40",
        "--set",
        "eval_maps=2",
        "--set",
        "learning_starts=20",
    ]
    tiny += ["--set", "hidden=4", "--set", "head=4", "--set", "batch=2", "--set", "replay_size=100"]
    tiny += ["--set", "burn_in=1", "--set", "train_len=2", "--set", "updates_per_step=1"]
    argv = [
        "train",
        "rsac",
        "--preset",
        "quad",
        "--steps",
        "40",
        "--run-root",
        str(tmp_path),
        "--no-progress",
    ]
    assert main([*argv, *tiny, "--reward", "step_cost=0.05", "--reward", "safe-distance-frac=0.15"]) == 0
    (run,) = tmp_path.iterdir()
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["preset"]["reward"]["step_cost"] == 0.05
    assert cfg["preset"]["reward"]["safe_distance_frac"] == 0.15
    assert cfg["args"]["reward"] == [["step_cost", 0.05], ["safe_distance_frac", 0.15]]


@pytest.mark.parametrize(
    ("reward", "message"),
    [
        ("step_cots=0.05", "unknown reward parameter; did you mean 'step_cost'?"),
        ("step_cost", "expected NAME=NUMBER"),
        ("step_cost=fast", "expected NAME=NUMBER"),
        ("step_cost=nan", "expected NAME=NUMBER"),
    ],
)
def test_a_bad_reward_override_exits_2_naming_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], reward: str, message: str
) -> None:
    argv = [
        "train",
        "rsac",
        "--steps",
        "10",
        "--run-root",
        str(tmp_path),
        "--reward",
        reward,
        "--no-progress",
    ]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and reward.split("=", maxsplit=1)[0] in err
    assert not any(tmp_path.iterdir())  # nothing written


def test_a_classical_baseline_refuses_a_reward_override(tmp_path: Path) -> None:
    assert main(["train", "planner", "--run-root", str(tmp_path), "--reward", "step_cost=0.1"]) == 2


def test_the_navigation_commands_run_through_the_hil_command(tmp_path: Path) -> None:
    from hil.cli import main as hil_main

    root = tmp_path / "runs"
    assert hil_main(["train", "prior", "--preset", "quad", "--run-root", str(root), "--eval-maps", "2"]) == 0
    assert hil_main(["nav-report", "--runs", str(root), "--out", str(tmp_path / "report")]) == 0
    assert (tmp_path / "report" / "report.md").is_file()
    assert hil_main(["nav-report", "--runs", str(tmp_path / "absent")]) == 2


def test_an_untagged_layered_rsac_run_without_smoothing_is_labelled_paper_loss(tmp_path: Path) -> None:
    from hil.learn.nav.report import PAPER_LOSS, collect

    def run(name: str, args: dict[str, object]) -> None:
        d = tmp_path / name
        d.mkdir()
        cfg = {"algo": "layered-rsac", "preset": {"name": "paper"}, "args": {"tag": "", **args}}
        (d / "config.json").write_text(json.dumps(cfg))
        (d / "curves.csv").write_text("env_steps,success_rate,extra_distance_ratio\n0,0.0,nan\n")

    run("old", {})  # from before the term: no smooth_* recorded
    run("off", {"smooth_approach": 0.0, "smooth_evade": 0.0})
    run("default", {"smooth_approach": 0.2, "smooth_evade": 0.2})
    run("tagged", {"tag": "sigma0.25"})
    keys = {k: len(v) for k, v in collect(tmp_path).items()}
    assert keys == {
        ("paper", "layered-rsac", PAPER_LOSS): 2,
        ("paper", "layered-rsac", ""): 1,
        ("paper", "layered-rsac", "sigma0.25"): 1,
    }


def _fake_run(root: Path, name: str, algo: str, tag: str, success: list[float], seed: int = 1) -> None:
    """A run directory as training leaves it: config.json and curves.csv, one evaluation per 5,000 steps."""
    run = root / name
    run.mkdir(parents=True)
    args = {"tag": tag, "seed": seed, "prior_std0": 0.15, "smooth_approach": 0.2, "smooth_evade": 0.2}
    (run / "config.json").write_text(json.dumps({"algo": algo, "args": args, "preset": {"name": "paper"}}))
    header = "env_steps,success_rate,extra_distance_ratio,episodes,extra_distance_ratio_terminal"
    rows = [f"{i * 5000},{s},{0.5 - 0.1 * s},200,0.02" for i, s in enumerate(success)]
    (run / "curves.csv").write_text("\n".join([header, *rows]) + "\n")


def _comparison_root(tmp_path: Path) -> Path:
    root = tmp_path / "runs"
    _fake_run(root, "layered-rsac_paper_s1_r", "layered-rsac", "r", [0.0, 0.5, 0.95, 0.99])
    _fake_run(root, "layered-rsac_paper_s2_r", "layered-rsac", "r", [0.0, 0.92], seed=2)  # stopped at 90 %
    _fake_run(root, "sac_paper_s1_r", "sac", "r", [0.0, 0.3, 0.6, 0.91])
    _fake_run(root, "sac_paper_s2_r", "sac", "r", [0.0, 0.2, 0.5, 0.8], seed=2)  # never got there
    _fake_run(root, "sac_paper_s1_other", "sac", "other", [0.0, 1.0])
    _fake_run(root, "planner_paper_s1", "planner", "", [0.87])
    return root


def test_a_comparisons_file_gives_its_groups_a_table_and_figures(tmp_path: Path) -> None:
    root = _comparison_root(tmp_path)
    spec = tmp_path / "comparisons.json"
    groups = ["layered-rsac (r)", "sac (r)", "planner"]
    spec.write_text(json.dumps([{"preset": "paper", "name": "r", "title": "reward r", "groups": groups}]))
    argv = ["nav-report", "--runs", str(root), "--out", str(tmp_path / "rep"), "--comparisons", str(spec)]
    assert main(argv) == 0
    text = (tmp_path / "rep" / "report.md").read_text()
    section = text.split("## paper: reward r", 1)[1].split("## Every run", 1)[0]
    rows = [line for line in section.splitlines() if line.startswith("| ") and "---" not in line][1:]
    assert [r.split(" | ")[0] for r in rows] == ["| layered-rsac (r)", "| sac (r)", "| planner"]
    assert "| 10,000, 5,000 | 7,500 | 0.990, 0.920 |" in rows[0]
    assert "| 15,000, never | > 15,000 |" in rows[1]  # the seed that never got there counts as its budget
    assert "sac (other)" not in section and "| paper | sac (other) |" in text  # still in the full table
    for fig in ("paper_r_success.png", "paper_r_extra.png"):
        assert (tmp_path / "rep" / fig).stat().st_size > 1000 and f"]({fig})" in text
    assert not (tmp_path / "rep" / "paper_success.png").exists()


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (None, "no such file"),
        ("{not json", "not JSON"),
        ("{}", "expected a non-empty list of comparisons"),
        ('["r"]', "entry 0: expected an object, got str"),
        ('[{"preset": "paper", "name": "r", "title": "t", "groups": ["planner"], "x": 1}]', "keys ['x']"),
        ('[{"preset": "paper", "name": "r", "groups": ["sac (r)"]}]', "'title' must be a non-empty string"),
        ('[{"preset": "paper", "name": "a/b", "title": "t", "groups": ["sac (r)"]}]', "it names files"),
        ('[{"preset": "paper", "name": "r", "title": "t", "groups": []}]', "'groups' must be a non-empty"),
        (
            '[{"preset": "paper", "name": "r", "title": "t", "groups": ["sac (rr)"]}]',
            "entry 0 (r): no runs for ['sac (rr)'] on preset 'paper'; groups found: ['layered-rsac (r)'",
        ),
        (
            '[{"preset": "quad", "name": "r", "title": "t", "groups": ["sac (r)"]}]',
            "no runs for ['sac (r)'] on preset 'quad'",
        ),
        (
            '[{"preset": "paper", "name": "r", "title": "t", "groups": ["sac (r)"]},'
            ' {"preset": "paper", "name": "r", "title": "u", "groups": ["planner"]}]',
            "entry 1: comparison paper/r given twice",
        ),
    ],
)
def test_a_bad_comparisons_file_exits_2_naming_the_entry(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], content: str | None, message: str
) -> None:
    root = _comparison_root(tmp_path)
    spec = tmp_path / "comparisons.json"
    if content is not None:
        spec.write_text(content)
    out = tmp_path / "rep"
    assert main(["nav-report", "--runs", str(root), "--out", str(out), "--comparisons", str(spec)]) == 2
    err = capsys.readouterr().err
    assert f"nav-report --comparisons {spec}" in err and message in err
    assert not out.exists()  # nothing half-written
