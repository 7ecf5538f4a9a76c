"""Learning curves: one run, or several runs overlaid (mean and spread over seeds per variant).

Usage::

    python -m torchrl_oc.utils.plot RUN_DIR [RUN_DIR ...] -o curve.png [--metric success_rate]

Each run directory holds a ``progress.csv`` and, optionally, a ``config.json`` whose ``variant``
(else the directory name) groups the runs; a group of several seeds is drawn as its mean with a
min-max band over the episodes all of its runs reached.
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure  # no pyplot: the user's matplotlib backend stays as it is

from torchrl_oc.utils.progress import ProgressLog

__all__ = ["main", "plot_runs"]


def _label(run_dir: Path) -> str:
    """``<label>/seed<k>/`` runs are grouped by ``<label>`` (the seeds of one configuration);
    other runs by their config's ``variant``, else by their folder name."""
    config = run_dir / "config.json"
    if not config.exists():
        return run_dir.name
    if run_dir.name.startswith("seed"):
        return run_dir.parent.name
    return str(json.loads(config.read_text()).get("variant", run_dir.name))


def plot_runs(
    run_dirs: Sequence[Path],
    output: Path,
    *,
    metric: str = "success_rate",
    x: str = "episodes",
    title: str | None = None,
) -> dict[str, int]:
    """Overlay the ``metric`` curves of ``run_dirs`` in one PNG.

    Args:
        run_dirs (sequence of Path): run directories with a ``progress.csv``.
        output (Path): the PNG to write.

    Keyword Args:
        metric (str): the column to plot. Defaults to ``"success_rate"``.
        x (str): the x column. Defaults to ``"episodes"``.
        title (str, optional): the figure title.

    Returns:
        dict: the number of runs per plotted label.

    Examples:
        >>> import tempfile
        >>> from pathlib import Path
        >>> root = Path(tempfile.mkdtemp())
        >>> for seed in (0, 1):
        ...     log = ProgressLog(root / f"seed{seed}" / "progress.csv", ["episodes", "success_rate"])
        ...     log.append({"episodes": 100, "success_rate": 0.1 * seed})
        ...     log.append({"episodes": 200, "success_rate": 0.2 + 0.1 * seed})
        >>> plot_runs([root / "seed0", root / "seed1"], root / "curve.png")
        {'seed0': 1, 'seed1': 1}
        >>> (root / "curve.png").exists()
        True
    """
    groups: dict[str, list[list[dict]]] = defaultdict(list)
    for run_dir in map(Path, run_dirs):
        progress = run_dir / "progress.csv"
        if not progress.exists():
            raise FileNotFoundError(f"{progress} does not exist: is {run_dir} a run directory?")
        rows = ProgressLog.read(progress)
        if rows and (metric not in rows[0] or x not in rows[0]):
            raise KeyError(f"{progress} has no column {metric!r} or {x!r}: {list(rows[0])}.")
        groups[_label(run_dir)].append(rows)
    fig = Figure(figsize=(7, 4.5))
    ax = fig.subplots()
    for label, runs in sorted(groups.items()):
        runs = [r for r in runs if r]
        if not runs:
            continue
        if len(runs) == 1:
            xs = np.array([r[x] for r in runs[0]])
            ax.plot(xs, [r[metric] for r in runs[0]], marker=".", label=label)
            continue
        common = sorted(set.intersection(*({r[x] for r in run} for run in runs)))
        values = np.array([[{r[x]: r[metric] for r in run}[c] for c in common] for run in runs])
        line = ax.plot(common, values.mean(0), label=f"{label} (mean of {len(runs)})")[0]
        ax.fill_between(common, values.min(0), values.max(0), color=line.get_color(), alpha=0.2)
    ax.set(xlabel=x, ylabel=metric, title=title or "")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    Path(output).parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(output, dpi=110)
    return {label: len(runs) for label, runs in sorted(groups.items())}


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dirs", nargs="+", type=Path)
    parser.add_argument("-o", "--output", type=Path, required=True)
    parser.add_argument("--metric", default="success_rate")
    parser.add_argument("--x", default="episodes")
    parser.add_argument("--title", default=None)
    args = parser.parse_args(argv)
    plot_runs(args.run_dirs, args.output, metric=args.metric, x=args.x, title=args.title)


if __name__ == "__main__":
    main()
