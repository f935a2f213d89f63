"""The scripts that turn committed results into the docs' tables (docs/results/*/*.py)."""

import json
import runpy
import sys
from pathlib import Path

import numpy as np
import pytest

from sb3_agdqn.experiments.studies import glimpse_settings

ROOT = Path(__file__).resolve().parents[1]


def _entry(per_seed: list[float]) -> dict:
    mean = sum(per_seed) / len(per_seed)
    return dict(n_finished=len(per_seed), seeds=list(range(len(per_seed))), train_wall_s=dict(mean=100.0),
                final=dict(success_rate=dict(mean=mean, ci=[min(per_seed), max(per_seed)], per_seed=per_seed)))


def test_table2_merges_failures_and_answers_fig7(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    settings = {s["setting"]: s for s in glimpse_settings(64)}
    summary = dict(meta=dict(env_kwargs={}), algorithms=dict(setting1=_entry([0.5, 0.6]), setting4=_entry([0.7, 0.8]),
                                                             setting5=_entry([0.6, 0.9])))
    (tmp_path / "summary.json").write_text(json.dumps(summary))
    outcome = dict(success=60, forward_into_obstacle=30, sideways_into_obstacle=5, into_wall=5, time_out=0)
    (tmp_path / "setting1_failures").mkdir()
    (tmp_path / "setting1_failures" / "failures.json").write_text(json.dumps(dict(
        runs={"setting1/seed_0": outcome, "setting1/seed_1": {**outcome, "success": 80, "forward_into_obstacle": 10}},
        glimpses={"setting1/seed_0": dict(widest_spread_px=3.0, covers_obstacle_ahead=0.5),
                  "setting1/seed_1": dict(widest_spread_px=6.0, covers_obstacle_ahead=0.9)})))
    monkeypatch.setattr(sys, "argv", ["table2.py", str(tmp_path)])
    runpy.run_path(str(ROOT / "docs/results/glimpses/table2.py"), run_name="__main__")
    out = capsys.readouterr().out
    rows = {line.split(" | ")[0]: line for line in out.splitlines() if line.startswith("| ")}
    # 140 of 200 episodes succeed, 40 of 200 fly forward into an obstacle; the spread and coverage span the runs.
    assert f"| 1 | {settings[1]['n_glimpses']} x {settings[1]['glimpse_size']} px" in rows["| 1"]
    assert "| 70% | 20% | 3.0-6.0 | 50-90% |" in rows["| 1"]
    assert "| - | - | - | - |" in rows["| 4"]  # no failures run: no columns made up
    lines = out.splitlines()
    assert "| larger glimpses, equal coverage | 4 (4 x 9 px) | 1 (13 x 5 px) | 1.00 |" in lines
    assert "| more 9 px glimpses | 5 (16 x 9 px) | 4 (4 x 9 px) | 0.50 |" in lines
    assert "Not run yet: setting(s) 2, 3, 6." in lines
    assert (tmp_path / "table2.png").stat().st_size > 0


def _curve(folder: Path, success: float, steps: int = 20000) -> None:
    folder.mkdir(parents=True)
    (folder / "curve.csv").write_text(f"timesteps,success_rate\n4000,0.5\n{steps},{success}\n")


def _failures(folder: Path, name: str, forward: list[int], usage: list[dict] | None = None, first: int = 0) -> None:
    runs = {f"{name}/seed_{k}": dict(success=100 - f, forward_into_obstacle=f) for k, f in enumerate(forward, first)}
    glimpses = {f"{name}/seed_{k}": u for k, u in enumerate(usage or [], first)}
    folder.mkdir(parents=True)
    (folder / "failures.json").write_text(json.dumps(dict(runs=runs, glimpses=glimpses)))


def test_acceptance_scorecard_reads_each_criterion(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for seed, success in enumerate([0.9, 0.9, 0.9]):
        _curve(tmp_path / f"init/runs/drqn_ortho/seed_{seed}", success)
    _curve(tmp_path / "init/extra_seeds/runs/drqn_ortho/seed_3", 0.9)
    _curve(tmp_path / "init/extra_seeds/runs/drqn_ortho/seed_4", 1.0, steps=12000)  # unfinished: left out
    _failures(tmp_path / "recipe/ortho_failures", "ortho", [10, 10, 10])
    _failures(tmp_path / "init/extra_seeds/drqn_ortho_failures", "drqn_ortho", [10], first=3)
    kwargs = dict(n_glimpses=4, glimpse_size=16)
    summary = dict(algorithms=dict(
        moving=dict(policy="AGDQNPolicy", hyperparams=dict(policy_kwargs=kwargs)),
        fixed=dict(policy="AGDQNPolicy", hyperparams=dict(policy_kwargs={**kwargs, "glimpse_kwargs": {
            "use_emission": False}})),
        few=dict(policy="AGDQNPolicy", hyperparams=dict(policy_kwargs=kwargs)),
        baseline=dict(policy="DRQNPolicy", hyperparams={})))
    (tmp_path / "remedies").mkdir()
    (tmp_path / "remedies/summary.json").write_text(json.dumps(summary))
    for seed, success in enumerate([0.95, 0.95, 0.85]):
        _curve(tmp_path / f"remedies/runs/moving/seed_{seed}", success)
        _curve(tmp_path / f"remedies/runs/fixed/seed_{seed}", 0.5)
    spread = [dict(widest_spread_px=w, covers_obstacle_ahead=c) for w, c in ((8, 0.9), (9, 0.8), (10, 0.95))]
    _failures(tmp_path / "remedies/moving_failures", "moving", [5, 5, 5], spread)
    _failures(tmp_path / "remedies/fixed_failures", "fixed", [20, 20, 20], spread[:2])
    for seed in range(2):  # as good as `moving` in every run, but 2 seeds
        _curve(tmp_path / f"remedies/runs/few/seed_{seed}", 0.95)
    _failures(tmp_path / "remedies/few_failures", "few", [5, 5], spread[:2])
    acceptance = runpy.run_path(str(ROOT / "docs/results/acceptance.py"))
    acceptance["main"](tmp_path)
    out = capsys.readouterr().out
    # DRQN: 4 finished seeds at 0.9; forward into an obstacle 40 of 400 episodes.
    assert "Reference: DRQN (zoo config, orthogonal init), 4 seeds, final success 0.900" in out
    assert "forward into an obstacle 10% over 4 runs" in out
    rows = {line.split(" | ")[0][2:]: line.split(" | ") for line in out.splitlines() if line.startswith("| remedies/")}
    assert set(rows) == {"remedies/moving", "remedies/fixed", "remedies/few"}  # the baseline is not an AG-DQN entry
    assert rows["remedies/few"][4] == "1.00" and rows["remedies/few"][8] == ".... |"  # under 3 seeds: nothing met
    moving, fixed = rows["remedies/moving"], rows["remedies/fixed"]
    # P(> DRQN): 8 of the 12 seed pairs (0.95 > 0.9; 0.85 < 0.9).
    assert moving[4] == "0.67" and moving[5] == "5%" and moving[6] == "8.0-10.0 (g/2 = 8)" and moving[7] == "80-95%"
    assert moving[8] == "xxxx |"
    # Fixed glimpses never meet the spread; a usage measure missing for one run fails "in every run".
    assert fixed[6] == "fixed" and fixed[8] == ".... |"
    assert "all four: remedies/moving." in out


def test_acceptance_usage_against_flight(capsys: pytest.CaptureFixture[str]) -> None:
    acceptance = runpy.run_path(str(ROOT / "docs/results/acceptance.py"))
    assert list(acceptance["ranks"](np.array([3.0, 1.0, 3.0, 2.0]))) == [2.5, 0.0, 2.5, 1.0]
    entries = []
    for name, base in (("a", 0.0), ("b", 0.5)):
        usage = {k: dict(spread_px=base + 0.1 * k, covers_obstacle_ahead=0.5) for k in range(3)}
        successes = {k: int(100 * (base + 0.1 * k)) for k in range(3)}
        outcomes = {k: dict(success=v, forward_into_obstacle=100 - v) for k, v in successes.items()}
        entries.append(acceptance["Entry"](name, "4 x 16 px", 16, True, {k: 0.5 for k in range(3)},
                                           outcomes=outcomes, usage=usage))
    acceptance["print_usage_against_flight"](entries)
    lines = capsys.readouterr().out.splitlines()
    # The success share rises with the spread in every run and within each entry; a constant measure has no rank order.
    spread = next(line for line in lines if line.startswith("| spread_px | 6 (2) | success |")).split(" | ")
    assert spread[3].startswith("+1.00 [") and spread[4].startswith("+1.00 [")
    # 6 runs in a perfect order: 2 of the 720 orders are as extreme (two-sided), and the p-value is near that.
    assert float(spread[3][7:-1]) < 0.01
    # Within each entry only the 3 seeds are shuffled: 2 of 6 orders per entry, a far weaker test.
    assert float(spread[4].rstrip(" |")[7:-1]) > float(spread[3][7:-1])
    assert not any(line.startswith("| covers_obstacle_ahead") for line in lines)  # the same in every run: no order
    assert not any(line.startswith("| widest_spread_px") for line in lines)  # measured in none of the runs


def test_resolution_table_counts_finished_runs_only(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    def run(folder: Path, success: float, steps: int = 20000) -> None:
        folder.mkdir(parents=True)
        rows = f"4000,720,0.5\n{steps},3600,{success}\n"
        (folder / "curve.csv").write_text("timesteps,train_wall_s,success_rate\n" + rows)

    for seed, success in enumerate([0.9, 0.8, 0.7]):
        run(tmp_path / f"init/runs/drqn_ortho/seed_{seed}", success)
        run(tmp_path / f"comparison_init/runs/agdqn/seed_{seed}", success - 0.05)
    for key, per_seed in (("agdqn", [0.95, 0.85]), ("drqn", [0.9])):
        for seed, success in enumerate(per_seed):
            run(tmp_path / f"comparison_128/runs/{key}/seed_{seed}", success)
    run(tmp_path / "comparison_128/runs/drqn/seed_1", 0.6, steps=8000)  # still running: listed, not counted
    ends = dict(success=70, forward_into_obstacle=20, sideways_into_obstacle=5, into_wall=5, time_out=0)
    for seed, success in enumerate([80, 60]):  # AG-DQN's two 128 px runs: 140 of 200 succeed, 60 fly into one ahead
        record = dict(counts={**ends, "success": success, "forward_into_obstacle": 100 - success - 10})
        (tmp_path / f"comparison_128/runs/agdqn/seed_{seed}/failures_100.json").write_text(json.dumps(record))
    (tmp_path / "remedies/saliency_centre_failures").mkdir(parents=True)  # where the 64 px runs' figures are
    (tmp_path / "remedies/saliency_centre_failures/failures.json").write_text(
        json.dumps(dict(runs={"saliency_centre/seed_0": ends, "other/seed_0": {**ends, "success": 0}})))
    table = runpy.run_path(str(ROOT / "docs/results/resolution/table.py"))
    table["main"](tmp_path)
    rows = {tuple(line.split(" | ")[:2]): line for line in capsys.readouterr().out.splitlines() if " px | " in line}
    # 64 px: AG-DQN 0.85 / 0.75 / 0.65 against DRQN 0.9 / 0.8 / 0.7: wins 3 of 9 pairs.
    assert rows[("| 64 px", "AG-DQN (default network)")].endswith(
        "| 0.85, 0.75, 0.65 | 0.33 | 70% / 20% (1) | 1.0, 1.0, 1.0 | - |")
    # 128 px: one of AG-DQN's two seeds beats DRQN's one finished seed; the unfinished seed is only listed.
    assert "| 2 | 0.900 [" in rows[("| 128 px", "AG-DQN (default network)")]
    assert "| 0.95, 0.85 | 0.50 | 70% / 20% (2) |" in rows[("| 128 px", "AG-DQN (default network)")]
    assert rows[("| 128 px", "DRQN")].endswith(
        "| 1 | 0.900 [0.900, 0.900] | 0.9 |  | - | 1.0 | seed_1: 0.600 at 8000 |")
    assert "| 0 | - | - | - | - | - |" in rows[("| 227 px", "AG-DQN (default network)")]


def _copy_runs(monkeypatch: pytest.MonkeyPatch, *args: str) -> None:
    monkeypatch.setattr(sys, "argv", ["copy_runs.py", *args])
    runpy.run_path(str(ROOT / "docs/results/copy_runs.py"), run_name="__main__")


def test_copy_runs_checks_the_spec_and_copies_the_runs_records(tmp_path: Path,
                                                              monkeypatch: pytest.MonkeyPatch) -> None:
    from sb3_agdqn.experiments.studies import build_specs

    spec = build_specs("comparison", algos=["drqn"], seeds=[1], steps=20_000, eval_freq=4_000, eval_episodes=40,
                       image_size=128)[0].to_json()
    source = tmp_path / "source" / "seed_1"
    source.mkdir(parents=True)
    files = {"curve.csv": "eval_step,timesteps\n0,0\n", "final.json": "{}\n", "failures_100.json": "{}\n",
             "model.zip": "weights"}
    for name, text in files.items():
        (source / name).write_text(text)
    # A run that differs only in what the copy may change (its checkpoint frequency, its study and name).
    (source / "spec.json").write_text(json.dumps({**spec, "checkpoint_freq": 1234, "study": "other", "name": "x"}))
    args = ["--study", "comparison", "--entry", "drqn", "--image-size", "128", "--source", str(tmp_path / "source"),
            "--out", str(tmp_path / "study"), "--seeds", "1"]
    _copy_runs(monkeypatch, *args)
    target = tmp_path / "study" / "runs" / "drqn" / "seed_1"
    assert {name: (target / name).read_text() for name in files} == files
    assert json.loads((target / "spec.json").read_text()) == spec
    assert "model.zip" in (tmp_path / "study" / "runs" / ".gitignore").read_text()
    # Trained at another size: refused, naming what differs.
    (source / "spec.json").write_text(json.dumps({**spec, "env_kwargs": {**spec["env_kwargs"], "image_size": 64}}))
    with pytest.raises(SystemExit, match=r"differs from comparison/drqn's in \['env_kwargs'\]"):
        _copy_runs(monkeypatch, *args)
    # Unfinished: refused.
    (source / "final.json").unlink()
    with pytest.raises(SystemExit, match="holds no finished run"):
        _copy_runs(monkeypatch, *args)
