"""Multi-seed statistics: per-seed values, IQM with a 95 % stratified-bootstrap interval.

Follows Agarwal et al., "Deep Reinforcement Learning at the Edge of the Statistical Precipice",
NeurIPS 2021 (https://arxiv.org/abs/2108.13264), through its library ``rliable``
(``pip install torchrl_oc[benchmarks]``; imported lazily).

Examples:
    >>> import numpy as np
    >>> from torchrl_oc.metrics.seeds import seed_statistics
    >>> stats = seed_statistics({"her": [0.02, 0.04, 0.04], "all": [0.98, 0.38, 0.98, 0.8, 0.46]})
    >>> stats["all"]["n_seeds"], round(stats["all"]["mean"], 2)
    (5, 0.72)
    >>> stats["all"]["iqm_ci"][0] <= stats["all"]["iqm"] <= stats["all"]["iqm_ci"][1]
    True
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

__all__ = ["interval_estimates", "seed_statistics"]


def _rliable():
    try:
        from rliable import library, metrics
    except ImportError as err:  # pragma: no cover - depends on the install
        raise ImportError(
            "multi-seed statistics need rliable: pip install 'torchrl_oc[benchmarks]'"
        ) from err
    return library, metrics


def interval_estimates(
    scores: Mapping[str, np.ndarray], reps: int = 2000, confidence: float = 0.95, seed: int = 0
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """IQM point estimates and stratified-bootstrap intervals over the first axis (seeds).

    Args:
        scores: name -> array ``[seeds, tasks_or_points]``; each column is aggregated
            separately (for a curve, pass one column per evaluation point).
        reps: bootstrap replications.
        confidence: interval coverage.
        seed: seeds the bootstrap, so the interval is reproducible.

    Returns:
        ``(point, interval)``: name -> ``[points]`` and name -> ``[2, points]``.
    """
    library, metrics = _rliable()
    point, interval = {}, {}
    # rliable 1.2's StratifiedBootstrap.update_indices draws from the global ``np.random`` and
    # ignores its ``random_state``: seed the global RNG here, and put its state back afterwards
    global_state = np.random.get_state()
    np.random.seed(seed)
    try:
        for name, values in scores.items():
            _one(library, metrics, name, values, reps, confidence, point, interval)
    finally:
        np.random.set_state(global_state)
    return point, interval


def _one(library, metrics, name, values, reps, confidence, point, interval) -> None:
    """IQM and interval of each column of one group ``[seeds, points]``, into point/interval."""
    values = np.asarray(values, dtype=float)
    if values.ndim != 2 or values.shape[0] < 1:
        raise ValueError(f"scores[{name!r}] must be [seeds, points], got shape {values.shape}")
    if not np.isfinite(values).all():
        raise ValueError(f"scores[{name!r}] holds non-finite values: {values.tolist()}")
    columns = {f"{name}/{j}": values[:, j : j + 1] for j in range(values.shape[1])}
    pe, ie = library.get_interval_estimates(
        columns,
        lambda x: np.array([metrics.aggregate_iqm(x)]),
        reps=reps,
        confidence_interval_size=confidence,
    )
    point[name] = np.array([pe[k][0] for k in columns])
    interval[name] = np.stack([ie[k][:, 0] for k in columns], axis=1)


def seed_statistics(
    values: Mapping[str, Sequence[float]], reps: int = 2000, seed: int = 0
) -> dict[str, dict]:
    """Per-seed values, mean, IQM and its 95 % bootstrap interval for each group of seeds.

    Args:
        values: name (a variant or preset) -> one final value per seed.
        reps: bootstrap replications.
        seed: seeds the bootstrap.

    Returns:
        name -> ``{"per_seed", "n_seeds", "mean", "iqm", "iqm_ci": [low, high]}``.
    """
    scores = {k: np.asarray(v, dtype=float).reshape(-1, 1) for k, v in values.items()}
    point, interval = interval_estimates(scores, reps=reps, seed=seed)
    return {
        name: {
            "per_seed": [float(x) for x in scores[name][:, 0]],
            "n_seeds": int(scores[name].shape[0]),
            "mean": float(scores[name].mean()),
            "iqm": float(point[name][0]),
            "iqm_ci": [float(interval[name][0, 0]), float(interval[name][1, 0])],
        }
        for name in scores
    }
