"""End-to-end runs of examples/cai_ddpg_her.py (as a user runs it): every variant, the release
preset, resume, the refusals and a diverging run. The pieces are tested in tests/cai/."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from torchrl_oc.cai.ddpg_her import CAI_VARIANTS, COLUMNS, VARIANTS
from torchrl_oc.utils import ProgressLog

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "cai_ddpg_her.py"

# a small but complete configuration: warm-up, CAI model training and rescoring, updates, evals
SMALL = [
    "--env", "FetchPush", "--warmup-episodes", "4", "--eval-every", "10",
    "--eval-episodes", "2", "--updates-per-episode", "2", "--batch-size", "32",
    "--cai-train-every", "4", "--cai-multiplier-initial", "0.25", "--cai-multiplier", "0.1",
    "--cai-samples", "8", "--buffer-episodes", "40", "--cai-diagnostics-episodes", "1",
    "--no-progress",
]  # fmt: skip


def run(*args: str, ok: bool = True) -> subprocess.CompletedProcess:
    """Run the example with ``args``; ``ok``: it must succeed (else it must fail)."""
    proc = subprocess.run(
        [sys.executable, str(EXAMPLE), *args],
        capture_output=True,
        text=True,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    assert (proc.returncode == 0) == ok, proc.stderr[-4000:]
    return proc


def summary(logdir: Path) -> dict:
    return json.loads((logdir / "summary.json").read_text())


def final_state(logdir: Path):
    state = torch.load(logdir / "checkpoint" / "state.pt", weights_only=False)
    return state["agent"]["loss"], state["run"]


# her and all cover every code path (all = bonus + act + prio); the others run with -m slow
SMOKE = [v if v in ("her", "all") else pytest.param(v, marks=pytest.mark.slow) for v in VARIANTS]


@pytest.mark.parametrize("variant", SMOKE)
def test_smoke_run_of_every_variant(variant, tmp_path):
    logdir = tmp_path / variant
    run(*SMALL, "--variant", variant, "--episodes", "12", "--eval-every", "6",
        "--logdir", str(logdir))  # fmt: skip
    out = summary(logdir)
    assert out["episodes"] == 12 and out["env_steps"] == 12 * 50
    assert out["updates"] == (12 - 4) * 2
    rows = ProgressLog.read(logdir / "progress.csv")
    assert [r["episodes"] for r in rows] == [6, 12]
    assert list(rows[0]) == list(COLUMNS)
    assert all(0 <= r["success_rate"] <= 1 for r in rows)
    assert (logdir / "progress.png").exists() and (logdir / "checkpoint" / "state.pt").exists()
    if variant in CAI_VARIANTS:
        # trained after episode 4, then every 4 episodes, and the buffer is rescored each time
        history = out["cai_history"]
        assert [h["episode"] for h in history] == [3, 7, 11]
        assert history[-1]["rescored"] == 12 * 50
        assert all(r["mean_cai"] == r["mean_cai"] for r in rows)  # not NaN
        calls = ProgressLog.read(logdir / "cai_calls.csv")  # one row per model-training call
        assert [r["episode"] for r in calls] == [3, 7, 11]
        steps = [sum(h["steps"] for h in history[: i + 1]) for i in range(3)]
        assert [r["model_steps"] for r in calls] == steps
        assert all(0 <= r["auc"] <= 1 and 0 <= r["buffer_object_moved"] <= 1 for r in calls)
        assert all(math.isfinite(r["held_out_nll"]) for r in calls)
        assert [r["buffer_episodes"] for r in calls] == [4, 8, 12]
    else:
        assert out["cai_history"] == []
        assert not (logdir / "cai_calls.csv").exists()


@pytest.mark.parametrize("preset", [None, "release"])
def test_resume_continues_exactly(preset, tmp_path):
    """A run killed after 4 episodes and resumed ends where a straight run does. The killed
    run's config.json is rewritten as runs before --cai-precision saved it (cai_bf16 keys)."""
    args = [*SMALL, "--variant", "all", "--eval-every", "4", "--checkpoint-every", "4"]
    if preset is not None:  # flags after the preset override it
        args = ["--preset", preset, *args, "--normalizer-warmup-batches", "2"]
    straight, split = tmp_path / "straight", tmp_path / "split"
    run(*args, "--episodes", "8", "--logdir", str(straight))
    run(*args, "--episodes", "4", "--logdir", str(split))  # "killed" after 4
    saved = json.loads((split / "config.json").read_text())
    for key in ("cai_precision", "cai_score_precision"):
        assert saved.pop(key) == "auto"
    saved.update(cai_bf16="False", cai_score_bf16="False")
    (split / "config.json").write_text(json.dumps(saved))
    run(*args, "--episodes", "8", "--logdir", str(split), "--resume")
    (loss_a, run_a), (loss_b, run_b) = final_state(straight), final_state(split)
    for key in loss_a:
        assert torch.equal(loss_a[key], loss_b[key]), key  # same batches and same actions
    assert run_a["episodes"] == run_b["episodes"] == 8

    def evaluations(r):  # what was measured, not when
        return [{k: repr(v) for k, v in row.items() if k != "wall_time_s"} for row in r["rows"]]

    assert evaluations(run_a) == evaluations(run_b)

    def calls(logdir):  # the checks after each model call: the same rows, none twice
        rows = ProgressLog.read(logdir / "cai_calls.csv")
        return [{k: v for k, v in r.items() if not k.endswith("_s")} for r in rows]

    assert [r["episode"] for r in calls(split)] == [3, 7]
    assert calls(straight) == calls(split)
    config = json.loads((straight / "config.json").read_text())
    assert config["optimizers"] == "separate"  # the default follows the release


def test_bad_input_is_refused_before_anything_is_written(tmp_path):
    logdir = tmp_path / "run"
    run(*SMALL, "--variant", "her", "--episodes", "4", "--logdir", str(logdir))
    before = (logdir / "progress.csv").read_text()
    proc = run(*SMALL, "--variant", "all", "--episodes", "8", "--logdir", str(logdir),
               "--resume", ok=False)  # fmt: skip
    assert "holds a run of another config" in proc.stderr and "variant" in proc.stderr
    proc = run(*SMALL, "--variant", "her", "--episodes", "4", "--logdir", str(logdir), ok=False)
    assert "already holds a run" in proc.stderr
    assert (logdir / "progress.csv").read_text() == before
    assert json.loads((logdir / "config.json").read_text())["variant"] == "her"


@pytest.mark.slow
def test_several_workers(tmp_path):
    logdir = tmp_path / "workers"
    run(*SMALL, "--variant", "all", "--episodes", "8", "--num-workers", "2", "--eval-every", "4",
        "--logdir", str(logdir))  # fmt: skip
    out = summary(logdir)
    assert out["episodes"] == 8 and out["env_steps"] == 8 * 50
    state = torch.load(logdir / "checkpoint" / "state.pt", weights_only=False)
    assert state["agent"]["cai"]["episodes"] == 8
    assert [r["episodes"] for r in ProgressLog.read(logdir / "progress.csv")] == [4, 8]


def test_a_non_finite_ddpg_loss_stops_the_run_at_its_last_checkpoint(tmp_path):
    """With lr 1e30 the first Adam step overflows the critic; the actor loss, computed after
    that step (separate optimisers, critic first), is not finite."""
    logdir = tmp_path / "diverges"
    args = [*SMALL, "--variant", "per", "--checkpoint-every", "4", "--eval-every", "4"]
    proc = run(*args, "--episodes", "8", "--lr", "1e30", "--logdir", str(logdir), ok=False)
    message = " ".join(proc.stderr.split())
    assert "stopped at episode 5" in message and "update 1 of 2" in message, message[-2000:]
    assert "actor loss is not finite" in message
    assert "last good checkpoint" in message and "(episode 4)" in message
    state = torch.load(logdir / "checkpoint" / "state.pt", weights_only=False)
    assert state["run"]["episodes"] == 4  # the last good checkpoint is left as it was


PRESETS = sorted(p.stem for p in (EXAMPLE.parent / "presets" / "cai_ddpg_her").glob("*.json"))


@pytest.mark.slow  # every preset for a few episodes: ~20 s each
@pytest.mark.parametrize("name", PRESETS)
def test_every_preset_runs(name, tmp_path):
    """Each preset runs as committed, shortened by the flags after it (which override it)."""
    logdir = tmp_path / name
    run("--preset", name, *SMALL, "--episodes", "8", "--eval-every", "8",
        "--normalizer-warmup-batches", "2", "--logdir", str(logdir))  # fmt: skip
    out = summary(logdir)
    assert out["episodes"] == 8 and out["updates"] == (8 - 4) * 2
    config = json.loads((logdir / "config.json").read_text())
    preset = json.loads((EXAMPLE.parent / "presets" / "cai_ddpg_her" / f"{name}.json").read_text())
    kept = set(preset["config"]) - {"env", "episodes", "eval_episodes", "cai_multiplier"}
    kept -= {
        "cai_multiplier_initial",
        "eval_every",
        "checkpoint_every",
        "normalizer_warmup_batches",
    }
    for key in kept:  # what the smoke flags do not override is the preset's
        assert config[key] == str(preset["config"][key]), key
    assert f"--preset {name}" in (logdir / "command.txt").read_text()
