"""Both examples with ``--collector ray`` (as scripts): the bad-input errors before anything is
written, and a run that resumes under Ray."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from torchrl_oc.utils import ProgressLog

pytest.importorskip("ray")

ROOT = Path(__file__).resolve().parents[2]
SMORL_SMALL = [
    "--n-objects", "1", "--warmup-steps", "20", "--pretrain-steps", "40", "--eval-every", "40",
    "--eval-episodes", "1", "--utd", "0.25", "--batch-size", "16", "--buffer-size", "1000",
    "--horizon", "10", "--num-cells", "32", "--head-dim", "4", "--checkpoint-every", "40",
    "--no-progress",
]  # fmt: skip
CAI_SMALL = [
    "--variant", "her", "--env", "FetchPush", "--warmup-episodes", "2", "--eval-every", "4",
    "--eval-episodes", "1", "--updates-per-episode", "2", "--batch-size", "16",
    "--buffer-episodes", "40", "--checkpoint-every", "4", "--no-progress",
]  # fmt: skip


def run(example: str, argv, **env) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(ROOT / "examples" / f"{example}.py"), *map(str, argv)],
        capture_output=True,
        text=True,
        env={**os.environ, "OMP_NUM_THREADS": "1", **env},
        cwd=ROOT,
    )


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("example,small", [("smorl", SMORL_SMALL), ("cai_ddpg_her", CAI_SMALL)])
def test_unreachable_ray_address_fails_before_writing(example, small, tmp_path):
    logdir = tmp_path / "run"
    address = f"127.0.0.1:{free_port()}"
    out = run(example, [*small, "--collector", "ray", "--logdir", logdir], RAY_ADDRESS=address)
    assert out.returncode != 0
    assert f"RAY_ADDRESS='{address}'" in out.stderr and "ray start --head" in out.stderr
    assert not logdir.exists()


@pytest.mark.slow
def test_smorl_run_on_ray_resumes(tmp_path):
    logdir = tmp_path / "run"
    args = [*SMORL_SMALL, "--collector", "ray", "--num-workers", "2", "--logdir", logdir]
    first = run("smorl", [*args, "--steps", "40"])
    assert first.returncode == 0, first.stderr[-2000:]
    second = run("smorl", [*args, "--steps", "80", "--resume"])
    assert second.returncode == 0, second.stderr[-2000:]
    assert [r["env_steps"] for r in ProgressLog.read(logdir / "progress.csv")] == [40, 80]
    summary = json.loads((logdir / "summary.json").read_text())
    assert summary["env_steps"] == 80 and summary["updates"] > 0


@pytest.mark.slow
def test_cai_all_run_on_ray_resumes(tmp_path):
    logdir = tmp_path / "run"
    args = [
        *CAI_SMALL, "--variant", "all", "--cai-train-every", "4", "--cai-multiplier-initial",
        "0.25", "--cai-multiplier", "0.1", "--cai-samples", "8", "--cai-diagnostics-episodes", "1",
        "--collector", "ray", "--num-workers", "2", "--logdir", logdir,
    ]  # fmt: skip
    first = run("cai_ddpg_her", [*args, "--episodes", "8"])
    assert first.returncode == 0, first.stderr[-2000:]
    second = run("cai_ddpg_her", [*args, "--episodes", "12", "--resume"])
    assert second.returncode == 0, second.stderr[-2000:]
    assert [r["episodes"] for r in ProgressLog.read(logdir / "progress.csv")] == [4, 8, 12]
    summary = json.loads((logdir / "summary.json").read_text())
    assert summary["episodes"] == 12 and len(summary["cai_history"]) >= 2
