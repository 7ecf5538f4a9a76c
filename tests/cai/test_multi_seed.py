"""Multi-seed summaries (torchrl_oc.cai.multi_seed) and benchmarks/cai_rl_seeds.py's JSON."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from torchrl_oc.cai.multi_seed import group_curve, summarize_group
from torchrl_oc.utils import ProgressLog

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "cai_rl_seeds.py"


def _write_group(folder: Path, curves: list[list[float]], every: int = 500) -> None:
    for seed, rates in enumerate(curves):
        log = ProgressLog(folder / f"seed{seed}" / "progress.csv", ["episodes", "success_rate"])
        for i, rate in enumerate(rates):
            log.append({"episodes": every * (i + 1), "success_rate": rate})


def test_summary_per_seed_and_partial_runs(tmp_path):
    group = tmp_path / "all"
    # seed 2 stops at 2,500 episodes: its 3,000 value is the last reached, marked partial
    _write_group(group, [[0.1, 0.2, 0.3, 0.5, 0.8, 0.9], [0.0] * 6, [0.2, 0.4, 0.6, 0.8, 0.9]])
    (group / "seed9").mkdir()  # started, no evaluation yet: skipped
    (group / "seed9" / "progress.csv").write_text("episodes,success_rate\n")
    summary = summarize_group(group, reps=200)
    assert [s["seed"] for s in summary["seeds"]] == [0, 1, 2]
    assert [s["success"]["3000"] for s in summary["seeds"]] == [0.9, 0.0, 0.9]
    assert [s["partial"]["3000"] for s in summary["seeds"]] == [False, False, True]
    assert summary["seeds"][2]["evaluated_at"]["3000"] == 2500
    assert summary["seeds"][0]["success"]["1000"] == 0.2
    at = summary["at"]["3000"]
    assert at["n_seeds"] == 3 and at["n_partial"] == 1
    assert at["mean"] == pytest.approx(0.6)
    assert at["iqm_ci"][0] <= at["iqm"] <= at["iqm_ci"][1]
    curve = group_curve(group, reps=200)
    assert curve["episodes"][-1] == 3000 and curve["n_seeds"][-1] == 2
    assert curve["mean"][0] == pytest.approx(0.1)
    assert all(
        lo <= m <= hi for lo, m, hi in zip(curve["iqm_low"], curve["iqm"], curve["iqm_high"])
    )
    with pytest.raises(FileNotFoundError, match="run group folder"):
        summarize_group(tmp_path / "empty")


def test_milestones_record_the_first_evaluation_reaching_a_level(tmp_path):
    group = tmp_path / "all"
    columns = ["episodes", "success_rate", "object_lifted"]
    for seed, lifted in enumerate([[0.0, 0.1, 0.3], [0.0, 0.0, 0.0]]):
        log = ProgressLog(group / f"seed{seed}" / "progress.csv", columns)
        for i, value in enumerate(lifted):
            log.append({"episodes": 1000 * (i + 1), "success_rate": value, "object_lifted": value})
    milestones = {"object_lifted": 0.2, "object_moved": 0.5}  # the second column is absent
    seeds = summarize_group(group, reps=50, milestones=milestones)["seeds"]
    assert seeds[0]["first_reaching"] == {"object_lifted>=0.2": 3000, "object_moved>=0.5": None}
    assert seeds[1]["first_reaching"]["object_lifted>=0.2"] is None
    assert "first_reaching" not in summarize_group(group, reps=50)["seeds"][0]


def test_seeds_script_writes_its_json_and_png(tmp_path):
    her, cai = tmp_path / "runs" / "her", tmp_path / "runs" / "all"
    _write_group(her, [[0.0, 0.02], [0.04, 0.02], [0.0, 0.04]], every=1500)
    _write_group(cai, [[0.5, 0.98], [0.3, 0.38], [0.9, 0.98], [0.6, 0.8], [0.2, 0.46]], every=1500)
    out = tmp_path / "out"
    subprocess.run(
        [
            sys.executable,
            str(SCRIPT),
            str(her),
            str(cai),
            "--output",
            str(out),
            "--reps",
            "200",
            "--curve-reps",
            "100",
        ],
        check=True,
        capture_output=True,
    )
    result = json.loads((out / "seeds.json").read_text())
    assert (out / "seeds.png").stat().st_size > 0
    assert set(result["groups"]) == {"her", "all"}
    assert {"cpu_model", "cpu_capability", "bf16_supported"} <= set(result["host"])
    assert str(tmp_path) not in result["command"]  # no machine paths
    final = result["groups"]["all"]["at"]["3000"]
    assert final["per_seed"] == [0.98, 0.38, 0.98, 0.8, 0.46]
    assert final["mean"] == pytest.approx(np.mean([0.98, 0.38, 0.98, 0.8, 0.46]))
    assert "1000" not in result["groups"]["all"]["at"]  # no evaluation by then
    assert result["groups"]["all"]["seeds"][0]["success"]["1000"] is None
    assert result["curves"]["her"]["episodes"] == [1500, 3000]


def test_held_out_seeds_are_summarised_apart(tmp_path):
    group = tmp_path / "all"
    _write_group(group, [[0.9], [0.8], [1.0], [0.2], [0.4]], every=3000)
    summary = summarize_group(group, budgets=[3000], reps=100, held_out=[3, 4, 7])
    assert [s["held_out"] for s in summary["seeds"]] == [False, False, False, True, True]
    assert summary["tuning"]["seeds"] == [0, 1, 2]
    assert summary["held_out"]["seeds"] == [3, 4]  # seed 7 has not run
    assert summary["held_out"]["at"]["3000"]["per_seed"] == [0.2, 0.4]
    assert summary["tuning"]["at"]["3000"]["mean"] == pytest.approx(0.9)
    assert summary["at"]["3000"]["n_seeds"] == 5  # over all seeds as before
    plain = summarize_group(group, budgets=[3000], reps=100)
    assert "held_out" not in plain and "held_out" not in plain["seeds"][0]
    # a group without any of the held-out seeds gets no split
    assert "tuning" not in summarize_group(group, budgets=[3000], reps=100, held_out=[9])
    out = tmp_path / "out"
    subprocess.run(
        [sys.executable, str(SCRIPT), str(group), "--output", str(out), "--reps", "100"]
        + ["--curve-reps", "50", "--held-out-seeds", "3", "4"],
        check=True,
        capture_output=True,
    )
    result = json.loads((out / "seeds.json").read_text())
    assert result["command"].endswith("--held-out-seeds 3 4")
    assert result["groups"]["all"]["held_out"]["seeds"] == [3, 4]
