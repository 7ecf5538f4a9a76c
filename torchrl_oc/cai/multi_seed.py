"""Multi-seed summaries of RL runs: success at fixed budgets, IQM and its interval, curves.

A *run group* is a folder ``<variant-or-preset>/`` holding one ``seed<k>/progress.csv`` per seed
(columns ``episodes`` and ``success_rate``, as written by ``examples/cai_ddpg_her.py``). Per
group, :func:`summarize_group` gives each seed's success at fixed episode budgets (the last
evaluation reached, marked partial, where a run stopped short), and the IQM with its 95 %
stratified-bootstrap interval over seeds (Agarwal et al. 2021,
https://arxiv.org/abs/2108.13264, through :mod:`torchrl_oc.metrics.seeds`);
:func:`group_curve` gives the mean and IQM curve with its interval band.

Examples:
    >>> import tempfile
    >>> from pathlib import Path
    >>> from torchrl_oc.utils import ProgressLog
    >>> group = Path(tempfile.mkdtemp()) / "all"
    >>> for seed, rates in enumerate([[0.1, 0.5, 0.9], [0.0, 0.2, 0.4], [0.2, 0.8]]):
    ...     log = ProgressLog(group / f"seed{seed}" / "progress.csv", ["episodes", "success_rate"])
    ...     for i, rate in enumerate(rates):
    ...         log.append({"episodes": 1000 * (i + 1), "success_rate": rate})
    >>> summary = summarize_group(group)
    >>> [s["success"]["3000"] for s in summary["seeds"]], summary["seeds"][2]["partial"]["3000"]
    ([0.9, 0.4, 0.8], True)
    >>> summary["at"]["3000"]["n_partial"], round(summary["at"]["1000"]["mean"], 6)
    (1, 0.1)
    >>> curve = group_curve(group)
    >>> curve["episodes"], curve["n_seeds"]
    ([1000.0, 2000.0, 3000.0], [3, 3, 2])
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from torchrl_oc.metrics.seeds import interval_estimates, seed_statistics
from torchrl_oc.utils.progress import ProgressLog

__all__ = ["first_reaching", "group_curve", "read_group", "success_at", "summarize_group"]

_SEED = re.compile(r"seed(\d+)$")


def first_reaching(
    rows: Sequence[dict], level: float, metric: str = "success_rate"
) -> float | None:
    """The first evaluation's episodes with ``metric`` at or above ``level`` (None: never).

    ``progress.csv`` holds float32 rates, so 45 of 50 reads 0.8999999761581421: the comparison
    allows for that rounding.

    >>> first_reaching([{"episodes": 100, "success_rate": 0.8999999761581421}], 0.9)
    100
    >>> first_reaching([{"episodes": 100, "success_rate": 0.88}], 0.9) is None
    True
    """
    for row in rows:
        if row[metric] >= level - 1e-6:
            return row["episodes"]
    return None


def read_group(group: str | Path, metric: str = "success_rate") -> dict[int, list[dict]]:
    """``{seed: rows}`` of the ``seed<k>/progress.csv`` files in ``group`` with at least one row.

    Raises:
        FileNotFoundError: no ``seed<k>/progress.csv`` with rows in ``group``.
        KeyError: a progress file lacks ``episodes`` or ``metric``.
    """
    group = Path(group)
    runs = {}
    for path in sorted(group.glob("seed*/progress.csv")):
        match = _SEED.match(path.parent.name)
        if match is None:
            continue
        rows = ProgressLog.read(path)
        if not rows:
            continue
        missing = {"episodes", metric} - set(rows[0])
        if missing:
            raise KeyError(f"{path} has no column {sorted(missing)}")
        runs[int(match.group(1))] = rows
    if not runs:
        raise FileNotFoundError(
            f"{group} holds no seed<k>/progress.csv with an evaluation: pass a run group folder "
            "(<variant-or-preset>/ with seed0/, seed1/, ...)."
        )
    return dict(sorted(runs.items()))


def success_at(
    rows: Sequence[dict], episodes: float, metric: str = "success_rate"
) -> tuple[float, float, bool]:
    """``(value, episodes evaluated, partial)`` at the evaluation of ``episodes``.

    The evaluation at ``episodes`` exactly if there is one, else the last one before it
    (``partial`` is True when the run never reached ``episodes``).

    Examples:
        >>> rows = [{"episodes": 100.0, "success_rate": 0.5}, {"episodes": 200.0, "success_rate": 0.7}]
        >>> success_at(rows, 200), success_at(rows, 300)
        ((0.7, 200.0, False), (0.7, 200.0, True))
    """
    before = [r for r in rows if r["episodes"] <= episodes]
    if not before:
        return float("nan"), float("nan"), True
    row = before[-1]
    return float(row[metric]), float(row["episodes"]), float(rows[-1]["episodes"]) < episodes


def summarize_group(
    group: str | Path,
    budgets: Sequence[int] = (1000, 2000, 3000),
    metric: str = "success_rate",
    reps: int = 2000,
    seed: int = 0,
    milestones: Mapping[str, float] | None = None,
    held_out: Sequence[int] = (),
) -> dict:
    """Per-seed values at each budget, and their mean, IQM and 95 % IQM interval.

    Args:
        milestones: ``{column: level}``; each seed then records the first evaluation at which
            that ``progress.csv`` column reached the level (``first_reaching``, e.g.
            ``{"object_lifted": 0.2}``: when the policy first lifts the object in a fifth of
            its test episodes), None where it never did or the column is absent.
        held_out: seeds that no tuning saw. Where the group has some, the statistics are also
            given apart for them (``"held_out"``) and for the other, tuning seeds
            (``"tuning"``), each ``{"seeds", "at"}``; ``"at"`` stays over all seeds.

    Returns:
        ``{"name", "seeds": [{"seed", "last_episodes", "success", "evaluated_at", "partial"
        (, "first_reaching")}], "at": {budget: {"per_seed", "n_seeds", "n_partial", "mean",
        "iqm", "iqm_ci"}}}``; budgets are string keys (as in JSON), milestones
        ``"column>=level"``.
    """
    runs = read_group(group, metric)
    seeds = []
    for k, rows in runs.items():
        entry = {"seed": k, "last_episodes": float(rows[-1]["episodes"])}
        if milestones:
            entry["first_reaching"] = {
                f"{column}>={level:g}": (
                    first_reaching(rows, level, column) if column in rows[0] else None
                )
                for column, level in milestones.items()
            }
        entry["success"], entry["evaluated_at"], entry["partial"] = {}, {}, {}
        for budget in budgets:
            value, at, partial = success_at(rows, budget, metric)
            finite = bool(np.isfinite(value))  # None: no evaluation at or before the budget
            entry["success"][str(budget)] = value if finite else None
            entry["evaluated_at"][str(budget)] = at if finite else None
            entry["partial"][str(budget)] = partial
        if held_out:
            entry["held_out"] = k in held_out
        seeds.append(entry)

    def statistics(members: list[dict]) -> dict:
        at = {}
        for budget in budgets:
            key = str(budget)
            values = [s["success"][key] for s in members if s["success"][key] is not None]
            if not values:
                continue
            stats = seed_statistics({key: values}, reps=reps, seed=seed)[key]
            stats["n_partial"] = sum(s["partial"][key] for s in members)
            at[key] = stats
        return at

    summary = {"name": Path(group).name, "seeds": seeds, "at": statistics(seeds)}
    held = [s for s in seeds if s.get("held_out")]
    if held:
        tuning = [s for s in seeds if not s.get("held_out")]
        for name, members in (("tuning", tuning), ("held_out", held)):
            if members:
                summary[name] = {
                    "seeds": [s["seed"] for s in members],
                    "at": statistics(members),
                }
    return summary


def group_curve(
    group: str | Path, metric: str = "success_rate", reps: int = 2000, seed: int = 0
) -> dict[str, list]:
    """Mean and IQM (with its 95 % interval) at every evaluated episode count of ``group``.

    Each point aggregates the seeds that reached it (``n_seeds``).
    """
    runs = read_group(group, metric)
    by_point: dict[float, list[float]] = {}
    for rows in runs.values():
        for row in rows:
            by_point.setdefault(float(row["episodes"]), []).append(float(row[metric]))
    episodes = sorted(by_point)
    curve = {"episodes": episodes, "n_seeds": [], "mean": [], "iqm": [], "iqm_low": []}
    curve["iqm_high"] = []
    for point in episodes:
        values = np.asarray(by_point[point], dtype=float).reshape(-1, 1)
        if values.shape[0] == 1:  # one seed: the value itself, no interval to estimate
            iqm, low, high = (float(values[0, 0]),) * 3
        else:
            point_iqm, interval = interval_estimates({"p": values}, reps=reps, seed=seed)
            iqm, low, high = point_iqm["p"][0], interval["p"][0, 0], interval["p"][1, 0]
        curve["n_seeds"].append(int(values.shape[0]))
        curve["mean"].append(float(values.mean()))
        curve["iqm"].append(float(iqm))
        curve["iqm_low"].append(float(low))
        curve["iqm_high"].append(float(high))
    return curve
