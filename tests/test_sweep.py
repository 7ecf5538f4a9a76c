"""Seed sweeps on Ray Tune (torchrl_oc.sweep) with tiny real runs of examples/cai_ddpg_her.py."""

from __future__ import annotations

import json
import os
import signal
import threading
import time

import pytest

from torchrl_oc import sweep
from torchrl_oc.utils import ProgressLog

ray = pytest.importorskip("ray")

# a tiny but complete DDPG + HER run: warm-up, updates, evaluations and checkpoints
TINY = [
    "--variant", "her", "--env", "FetchPush", "--warmup-episodes", "2", "--eval-every", "2",
    "--eval-episodes", "1", "--updates-per-episode", "2", "--batch-size", "16",
    "--buffer-episodes", "40", "--checkpoint-every", "2", "--no-progress",
]  # fmt: skip


@pytest.fixture(scope="module")
def cluster():
    from torchrl_oc.collectors import init_ray

    if ray.is_initialized():
        ray.shutdown()
    init_ray(2)  # ray.init(num_cpus=2, include_dashboard=False)
    yield
    ray.shutdown()


def test_parse_and_refuse_before_writing(tmp_path):
    assert sweep.parse_seeds("0-2,7") == [0, 1, 2, 7]
    with pytest.raises(ValueError, match="distinct seeds"):
        sweep.parse_seeds("1,1")
    with pytest.raises(SystemExit):
        sweep.parse_args(["cai_ddpg_her", "--", "--seed", "3"])
    args, example_args = sweep.parse_args(
        ["smorl", "--seeds", "0-1", "--", "--steps", "9", "--logdir", str(tmp_path / "x")]
    )
    assert args.logdir == (tmp_path / "x").resolve() and example_args == ["--steps", "9"]
    (tmp_path / "x" / "seed1").mkdir(parents=True)
    (tmp_path / "x" / "seed1" / "config.json").write_text("{}")
    with pytest.raises(SystemExit, match=r"seeds \[1\].*--resume"):
        sweep.main(["smorl", "--seeds", "0-1", "--", "--logdir", str(tmp_path / "x")])
    assert sorted(p.name for p in (tmp_path / "x").iterdir()) == ["seed1"]


def test_trial_reports_each_evaluation_of_a_run(tmp_path):
    rows = []
    config = {"seed": 3, "script": str(sweep.example_script("cai_ddpg_her")), "poll_s": 0.2,
              "args": [*TINY, "--episodes", "4"], "logdir": str(tmp_path)}  # fmt: skip
    last = sweep.run_trial(config, report=rows.append)
    saved = ProgressLog.read(tmp_path / "seed3" / "progress.csv")
    assert [r["episodes"] for r in saved] == [2, 4]
    assert [r["episodes"] for r in rows] == [2, 4] and rows[-1]["seed"] == 3
    assert last["episodes"] == 4
    assert json.loads((tmp_path / "seed3" / "config.json").read_text())["seed"] == "3"


def test_two_seed_sweep_writes_both_runs(cluster, tmp_path):
    results = sweep.main(
        ["cai_ddpg_her", "--seeds", "0-1", "--poll-s", "0.5", "--",
         *TINY, "--episodes", "4", "--logdir", str(tmp_path)]
    )  # fmt: skip
    assert len(results) == 2 and all(r.error is None for r in results)
    for seed in (0, 1):
        run = tmp_path / f"seed{seed}"
        assert (run / "summary.json").exists()
        assert [r["episodes"] for r in ProgressLog.read(run / "progress.csv")] == [2, 4]
    assert sorted(r.metrics["seed"] for r in results) == [0, 1]
    # --resume on the finished sweep restores it from <logdir>/tune and runs nothing again
    logs = sorted((tmp_path / "tune_logs").glob("*.log"))
    again = sweep.main(
        ["cai_ddpg_her", "--seeds", "0-1", "--resume", "--",
         *TINY, "--episodes", "4", "--logdir", str(tmp_path)]
    )  # fmt: skip
    assert len(again) == 2 and all(r.error is None for r in again)
    assert sorted((tmp_path / "tune_logs").glob("*.log")) == logs


def test_killed_trial_is_retried_with_resume_and_completes(cluster, tmp_path):
    run = tmp_path / "seed0"
    pid_file = tmp_path / "tune_logs" / "seed0.pid"
    killed = []

    def kill_after_first_checkpoint():
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and not killed:
            if pid_file.exists() and (run / "checkpoint" / "state.pt").exists():
                pid = int(pid_file.read_text())
                if not (run / "summary.json").exists():
                    os.kill(pid, signal.SIGKILL)
                    killed.append(pid)
                return
            time.sleep(0.05)

    killer = threading.Thread(target=kill_after_first_checkpoint)
    killer.start()
    results = sweep.main(
        ["cai_ddpg_her", "--seeds", "0", "--poll-s", "0.2", "--",
         *TINY, "--episodes", "30", "--logdir", str(tmp_path)]
    )  # fmt: skip
    killer.join()
    assert killed, "the run ended before its first checkpoint could be killed"
    assert results[0].error is None
    logs = sorted((tmp_path / "tune_logs").glob("seed0.attempt*.log"))
    assert len(logs) == 2 and "--resume" in logs[1].read_text().splitlines()[0]
    episodes = [r["episodes"] for r in ProgressLog.read(run / "progress.csv")]
    assert episodes == list(range(2, 31, 2))  # every evaluation once, none duplicated
    assert json.loads((run / "summary.json").read_text())["episodes"] == 30
