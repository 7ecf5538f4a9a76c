"""SMORL learning curves: average final object distance against env steps, with the passive line."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from torchrl_oc.utils.progress import ProgressLog

__all__ = ["plot_distance_runs", "plot_seed_groups", "run_label"]


def run_label(run_dir: Path) -> str:
    """``"<preset> seed<k>"`` for a ``<preset>/seed<k>/`` run (the results layout), else the
    folder's name with the config's seed.

    Examples:
        >>> run_label(Path("benchmarks/results/smorl/gt_attention_2obj_70k/seed0"))
        'gt_attention_2obj_70k seed0'
    """
    run_dir = Path(run_dir)
    if run_dir.name.startswith("seed"):
        return f"{run_dir.parent.name} {run_dir.name}"
    config = run_dir / "config.json"
    seed = json.loads(config.read_text()).get("seed", "?") if config.exists() else "?"
    return f"{run_dir.name} seed{seed}"


def _group(run_dir: Path) -> str:
    return run_dir.parent.name if run_dir.name.startswith("seed") else run_label(run_dir)


def plot_distance_runs(
    run_dirs: Sequence[Path],
    output: Path,
    *,
    title: str | None = None,
    metric: str = "avg_final_distance",
    x: str = "env_steps",
) -> int:
    """Plot ``metric`` of each run (solid) and its ``passive_distance`` (dashed) in one PNG.

    The passive policy moves nothing, so its final distance is the distance at reset; the dashed
    line is measured on the same evaluation episodes as the solid curve, point by point. Runs
    are labelled by preset and seed (:func:`run_label`); the seeds of one preset
    (``<preset>/seed<k>/``, two or more) are drawn as their IQM with a 95 % stratified-bootstrap
    band (:func:`torchrl_oc.metrics.seeds.interval_estimates`) over the evaluations all of them
    reached.

    Args:
        run_dirs (sequence of Path): run directories with a ``progress.csv``.
        output (Path): the PNG.

    Keyword Args:
        title (str, optional): figure title.
        metric (str): the column to plot. Defaults to ``"avg_final_distance"``.
        x (str): the x column. Defaults to ``"env_steps"``.

    Returns:
        int: the number of runs drawn.

    Examples:
        >>> import tempfile
        >>> from pathlib import Path
        >>> root = Path(tempfile.mkdtemp())
        >>> log = ProgressLog(root / "run" / "progress.csv",
        ...                   ["env_steps", "avg_final_distance", "passive_distance"])
        >>> log.append({"env_steps": 100, "avg_final_distance": 0.2, "passive_distance": 0.25})
        >>> plot_distance_runs([root / "run"], root / "curve.png"), (root / "curve.png").exists()
        (1, True)
    """
    groups: dict[str, list[tuple[Path, list[dict]]]] = {}
    for run_dir in map(Path, run_dirs):
        progress = run_dir / "progress.csv"
        if not progress.exists():
            raise FileNotFoundError(f"{progress} does not exist: is {run_dir} a run directory?")
        rows = ProgressLog.read(progress)
        if not rows:
            continue
        if metric not in rows[0] or x not in rows[0]:
            raise KeyError(f"{progress} has no column {metric!r} or {x!r}: {list(rows[0])}.")
        groups.setdefault(_group(run_dir), []).append((run_dir, rows))
    fig = Figure(figsize=(7, 4.5))
    ax = fig.subplots()
    drawn = 0
    for name, runs in groups.items():
        if len(runs) == 1:
            run_dir, rows = runs[0]
            xs = [r[x] for r in rows]
            line = ax.plot(xs, [r[metric] for r in rows], marker=".", label=run_label(run_dir))[0]
            passive = [r.get("passive_distance") for r in rows]
        else:  # several seeds of one preset: IQM and its interval over the common evaluations
            from torchrl_oc.metrics.seeds import interval_estimates

            n = min(len(rows) for _, rows in runs)
            xs = [r[x] for r in runs[0][1][:n]]
            values = np.array([[r[metric] for r in rows[:n]] for _, rows in runs])
            point, interval = interval_estimates({name: values})
            label = f"{name} (IQM of {len(runs)} seeds, 95 % CI)"
            line = ax.plot(xs, point[name], marker=".", label=label)[0]
            ax.fill_between(xs, *interval[name], color=line.get_color(), alpha=0.2)
            passive = [
                None if None in col else float(np.mean(col))
                for col in zip(*[[r.get("passive_distance") for r in rows[:n]] for _, rows in runs])
            ]
        if None not in passive:
            ax.plot(xs, passive, color=line.get_color(), linestyle="--", alpha=0.7, linewidth=1)
        drawn += len(runs)
    ax.plot([], [], "k--", linewidth=1, label="passive policy (moves nothing)")
    ax.set(xlabel=x, ylabel=f"{metric} (m)", title=title or "")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7)  # beside the curves
    Path(output).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(output, dpi=110, bbox_inches="tight")
    return drawn


def plot_seed_groups(groups: list[Path], stats: dict, output: Path) -> None:
    """Left: each group's per-seed values (labelled by seed) and IQM with its interval; right:
    every seed's final distance / passive over training, labelled by preset and seed.
    ``stats`` is :func:`torchrl_oc.smorl.multi_seed.summarize_groups` of ``groups``."""
    from torchrl_oc.smorl.multi_seed import ratio_curve, seed_runs

    fig = Figure(figsize=(12, 4.8))
    left, right = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1, 1.4]})
    names = list(stats)
    for i, name in enumerate(names):
        ((budget, s),) = stats[name]["at"].items()
        seeds = [f"seed{entry['seed']}" for entry in stats[name]["seeds"]]
        jitter = np.linspace(-0.15, 0.15, len(seeds)) if len(seeds) > 1 else [0]
        for dx, value, seed in zip(jitter, s["per_seed"], seeds):
            left.scatter(i + dx, value, s=18, color="grey", zorder=3)
            left.annotate(
                seed, (i + dx, value), fontsize=6, xytext=(3, 2), textcoords="offset points"
            )
        low, high = s["iqm_ci"]
        left.errorbar(
            i, s["iqm"], yerr=[[s["iqm"] - low], [high - s["iqm"]]], fmt="D", color="C0",
            capsize=4, label="IQM, 95 % bootstrap CI" if i == 0 else None,
        )  # fmt: skip
    left.axhline(1.0, color="k", linestyle="--", linewidth=1, label="passive policy")
    labels = [
        f"{n}\n({len(stats[n]['seeds'])} seed(s), {int(next(iter(stats[n]['at']))):,} steps)"
        for n in names
    ]
    left.set_xticks(range(len(names)), labels,
                    rotation=20, ha="right", fontsize=6)  # fmt: skip
    left.set(ylabel="final distance / passive", title="at each group's budget, per seed")
    left.legend(fontsize=7)
    left.grid(alpha=0.3)
    for group in groups:
        for run in seed_runs(group):
            steps, ratios = ratio_curve(run)
            right.plot(steps, ratios, marker=".", linewidth=1, label=run_label(run))
    right.axhline(1.0, color="k", linestyle="--", linewidth=1)
    right.set(xlabel="env steps", ylabel="final distance / passive", title="evaluations")
    right.legend(fontsize=6)
    right.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(output, dpi=110, bbox_inches="tight")
