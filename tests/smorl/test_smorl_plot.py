"""plot_distance_runs: legends name preset and seed; several seeds draw one IQM band."""

from __future__ import annotations

import json

import pytest

from torchrl_oc.smorl.multi_seed import summarize_groups
from torchrl_oc.smorl.plot import plot_distance_runs, plot_seed_groups, run_label
from torchrl_oc.utils import ProgressLog


def _run(path, finals, seed):
    log = ProgressLog(
        path / "progress.csv", ["env_steps", "avg_final_distance", "passive_distance"]
    )
    for i, d in enumerate(finals):
        log.append({"env_steps": 100 * (i + 1), "avg_final_distance": d, "passive_distance": 0.25})
    (path / "config.json").write_text(json.dumps({"seed": str(seed)}))
    return path


def test_labels_and_seed_bands(tmp_path, monkeypatch):
    runs = [_run(tmp_path / "gt_attention_3obj" / f"seed{k}", [0.2, 0.1 + 0.01 * k], k)
            for k in range(3)]  # fmt: skip
    other = _run(tmp_path / "gt_flat_3obj" / "seed0", [0.25, 0.24], 0)
    assert run_label(runs[1]) == "gt_attention_3obj seed1"
    assert run_label(_run(tmp_path / "loose", [0.2], 4)) == "loose seed4"
    labels = []
    from matplotlib.axes import Axes

    plot = Axes.plot

    def spy(self, *args, label=None, **kwargs):
        labels.append(label)
        return plot(self, *args, label=label, **kwargs)

    monkeypatch.setattr(Axes, "plot", spy)  # matplotlib's, to read the legend entries
    assert plot_distance_runs([*runs, other], tmp_path / "curve.png") == 4
    named = [label for label in labels if label]
    assert named == [
        "gt_attention_3obj (IQM of 3 seeds, 95 % CI)",
        "gt_flat_3obj seed0",
        "passive policy (moves nothing)",
    ]
    assert (tmp_path / "curve.png").stat().st_size > 0
    with pytest.raises(FileNotFoundError):
        plot_distance_runs([tmp_path / "nothing"], tmp_path / "x.png")


def test_seeds_benchmark_aggregates_each_group(tmp_path):
    """summarize_groups (benchmarks/smorl_seeds.py): per-seed final ratio, IQM and its interval per run group."""
    for k, final in enumerate([0.10, 0.125, 0.15, 0.2]):
        _run(tmp_path / "gt_attention_3obj" / f"seed{k}", [0.2, final], k)
    _run(tmp_path / "gt_flat_3obj" / "seed0", [0.25, 0.25], 0)
    groups = [tmp_path / "gt_attention_3obj", tmp_path / "gt_flat_3obj"]
    stats = summarize_groups(groups)
    (key,) = stats["gt_attention_3obj"]["at"]  # no config.json steps: the last env steps
    attention, flat = stats["gt_attention_3obj"]["at"][key], stats["gt_flat_3obj"]["at"][key]
    assert key == "200" and attention["per_seed"] == pytest.approx([0.4, 0.5, 0.6, 0.8])
    assert [s["seed"] for s in stats["gt_attention_3obj"]["seeds"]] == [0, 1, 2, 3]
    assert attention["n_seeds"] == 4 and attention["n_partial"] == 0
    assert attention["iqm"] == pytest.approx(0.55)  # the middle two of four
    low, high = attention["iqm_ci"]
    assert 0.4 <= low <= attention["iqm"] <= high <= 0.8
    assert flat["per_seed"] == [1.0] and flat["iqm_ci"] == [1.0, 1.0]
    plot_seed_groups(groups, stats, tmp_path / "seeds.png")
    assert (tmp_path / "seeds.png").stat().st_size > 0
    with pytest.raises(FileNotFoundError, match="no seed"):
        summarize_groups([tmp_path / "empty"])
