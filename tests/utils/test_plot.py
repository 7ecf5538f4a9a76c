"""Tests of torchrl_oc.utils.plot and torchrl_oc.utils.progress."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from torchrl_oc.utils import ProgressLog
from torchrl_oc.utils.plot import plot_runs


def _run(root, variant, seed, values):
    run_dir = root / variant / f"seed{seed}"
    log = ProgressLog(run_dir / "progress.csv", ["episodes", "success_rate"])
    for i, v in enumerate(values):
        log.append({"episodes": 100 * (i + 1), "success_rate": v})
    (run_dir / "config.json").write_text(json.dumps({"variant": variant}))
    return run_dir


def test_cli_overlays_variants_and_seeds(tmp_path):
    dirs = [
        _run(tmp_path, "her", 0, [0.0, 0.1]),
        _run(tmp_path, "her", 1, [0.0, 0.2, 0.3]),
        _run(tmp_path, "all", 0, [0.2, 0.6]),
    ]
    out = tmp_path / "curve.png"
    subprocess.run(
        [sys.executable, "-m", "torchrl_oc.utils.plot", *map(str, dirs), "-o", str(out)],
        check=True,
    )
    assert out.stat().st_size > 1000
    assert plot_runs(dirs, tmp_path / "again.png") == {"all": 1, "her": 2}


def test_importing_and_plotting_leave_the_matplotlib_backend_alone(tmp_path):
    """The library draws on matplotlib.figure.Figure: a user's backend stays theirs."""
    run = _run(tmp_path, "her", 0, [0.1, 0.2])
    code = (
        "import sys, matplotlib; matplotlib.use('svg'); "
        "import torchrl_oc, torchrl_oc.slot_training, torchrl_oc.utils.plot as plot; "
        "plot.plot_runs([sys.argv[1]], sys.argv[2]); print(matplotlib.get_backend())"
    )
    out = tmp_path / "curve.png"
    done = subprocess.run(
        [sys.executable, "-c", code, str(run), str(out)], capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.split()[-1] == "svg" and out.stat().st_size > 1000


def test_configurations_of_one_variant_are_not_averaged(tmp_path):
    # <label>/seed<k>: two configurations of variant "all" stay two curves
    a = _run(tmp_path, "all", 0, [0.1, 0.2])
    b = _run(tmp_path, "all-release-config", 0, [0.3, 0.4])
    (b / "config.json").write_text(json.dumps({"variant": "all"}))
    assert plot_runs([a, b], tmp_path / "c.png") == {"all": 1, "all-release-config": 1}


def test_missing_run_and_column(tmp_path):
    with pytest.raises(FileNotFoundError, match="is .* a run directory"):
        plot_runs([tmp_path / "nope"], tmp_path / "x.png")
    run = _run(tmp_path, "her", 0, [0.1])
    with pytest.raises(KeyError, match="no column 'reward'"):
        plot_runs([run], tmp_path / "x.png", metric="reward")


def test_progress_log_resumes_from_saved_rows(tmp_path):
    path = tmp_path / "progress.csv"
    log = ProgressLog(path, ["episodes", "success_rate"])
    log.append({"episodes": 1, "success_rate": 0.5})
    saved = list(log.rows)
    log.append({"episodes": 2, "success_rate": 0.7})  # logged after the checkpoint
    ProgressLog(path, ["episodes", "success_rate"], rows=saved)
    assert ProgressLog.read(path) == [{"episodes": 1.0, "success_rate": 0.5}]
    with pytest.raises(KeyError, match="lacks the columns"):
        log.append({"episodes": 3})
