"""SMORL learning curves: average final object distance against env steps, with the passive line."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from torchrl_oc.utils.progress import ProgressLog  # noqa: E402

__all__ = ["plot_distance_runs"]


def _label(run_dir: Path) -> str:
    config = run_dir / "config.json"
    if config.exists():
        cfg = json.loads(config.read_text())
        return (
            f"{cfg.get('representation', '?')} {cfg.get('policy', '?')} seed{cfg.get('seed', '?')}"
        )
    return run_dir.name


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
    line is measured on the same evaluation episodes as the solid curve, point by point.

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
    fig, ax = plt.subplots(figsize=(7, 4.5))
    drawn = 0
    for run_dir in map(Path, run_dirs):
        progress = run_dir / "progress.csv"
        if not progress.exists():
            raise FileNotFoundError(f"{progress} does not exist: is {run_dir} a run directory?")
        rows = ProgressLog.read(progress)
        if not rows:
            continue
        if metric not in rows[0] or x not in rows[0]:
            raise KeyError(f"{progress} has no column {metric!r} or {x!r}: {list(rows[0])}.")
        xs = [r[x] for r in rows]
        line = ax.plot(xs, [r[metric] for r in rows], marker=".", label=_label(run_dir))[0]
        if "passive_distance" in rows[0]:
            passive = [r["passive_distance"] for r in rows]
            ax.plot(xs, passive, color=line.get_color(), linestyle="--", alpha=0.7, linewidth=1)
        drawn += 1
    ax.plot([], [], "k--", linewidth=1, label="passive policy (moves nothing)")
    ax.set(xlabel=x, ylabel=f"{metric} (m)", title=title or "")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    Path(output).parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(output, dpi=110)
    plt.close(fig)
    return drawn
