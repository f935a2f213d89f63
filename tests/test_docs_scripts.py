"""The scripts that turn committed results into the docs' tables (docs/results/*/*.py)."""

import json
import runpy
import sys
from pathlib import Path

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
