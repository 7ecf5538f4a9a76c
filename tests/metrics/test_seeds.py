"""metrics.seeds: IQM with a stratified-bootstrap interval (rliable), per seed group."""

from __future__ import annotations

import numpy as np
import pytest

from torchrl_oc.metrics import interval_estimates, seed_statistics


def test_iqm_is_the_interquartile_mean_and_inside_its_interval():
    values = [0.0, 0.1, 0.5, 0.6, 0.9, 1.0, 1.0, 0.2]
    stats = seed_statistics({"a": values}, reps=500)["a"]
    # IQM of 8 values: the mean of the middle 4 (scipy's trimmed mean at 25 %)
    assert stats["iqm"] == pytest.approx(np.mean(sorted(values)[2:6]))
    low, high = stats["iqm_ci"]
    assert low <= stats["iqm"] <= high and high - low > 0
    assert stats["per_seed"] == values and stats["n_seeds"] == 8


def test_bootstrap_is_reproducible_and_separates_distinct_groups():
    rng = np.random.default_rng(0)
    groups = {"low": rng.uniform(0.0, 0.1, 6), "high": rng.uniform(0.8, 1.0, 6)}
    a = seed_statistics(groups, reps=500, seed=3)
    b = seed_statistics(groups, reps=500, seed=3)
    assert a == b
    assert a["low"]["iqm_ci"][1] < a["high"]["iqm_ci"][0]


def test_curves_and_bad_input():
    point, interval = interval_estimates({"x": np.tile(np.arange(3.0), (4, 1))}, reps=200)
    assert point["x"].tolist() == [0.0, 1.0, 2.0] and interval["x"].shape == (2, 3)
    with pytest.raises(ValueError, match="non-finite"):
        seed_statistics({"x": [0.1, float("nan")]})
    with pytest.raises(ValueError, match=r"must be \[seeds, points\]"):
        interval_estimates({"x": np.zeros(3)})
