"""SMORL over seeds: each seed's final distance ratio at its group's budget, IQM and interval.

A *run group* is a folder ``<preset>/`` holding one ``examples/smorl.py`` run per seed
(``seed<k>/`` with ``progress.csv`` and ``config.json``). A seed's value is the average final
object distance over the passive policy's on the same episodes (lower is better, 1 is passive)
at its last evaluation within the group's budget (the runs' ``--steps``).
:func:`summarize_groups` gives, per group, each seed's value and the IQM with its 95 %
stratified-bootstrap interval (Agarwal et al. 2021, https://arxiv.org/abs/2108.13264, through
:func:`torchrl_oc.metrics.seeds.seed_statistics`), in the layout of
:func:`torchrl_oc.cai.multi_seed.summarize_group`.

Examples:
    >>> import tempfile
    >>> from pathlib import Path
    >>> from torchrl_oc.utils import ProgressLog
    >>> group = Path(tempfile.mkdtemp()) / "gt_attention_3obj"
    >>> for seed, final in enumerate([0.1, 0.15, 0.2]):
    ...     columns = ["env_steps", "avg_final_distance", "passive_distance"]
    ...     log = ProgressLog(group / f"seed{seed}" / "progress.csv", columns)
    ...     log.append({"env_steps": 100, "avg_final_distance": final, "passive_distance": 0.25})
    >>> stats = summarize_groups([group])["gt_attention_3obj"]
    >>> [round(v, 6) for v in stats["at"]["100"]["per_seed"]]
    [0.4, 0.6, 0.8]
"""

from __future__ import annotations

import json
from pathlib import Path

from torchrl_oc.metrics.seeds import seed_statistics
from torchrl_oc.utils.progress import ProgressLog
from torchrl_oc.utils.run_dir import portable_path

__all__ = ["ratio_curve", "run_budget", "seed_runs", "summarize_groups"]


def seed_runs(group: Path) -> list[Path]:
    """The seed runs of a group (``seed<k>/`` with an evaluated ``progress.csv``), by seed."""
    runs = [
        run
        for run in group.glob("seed*")
        if (run / "progress.csv").exists() and ProgressLog.read(run / "progress.csv")
    ]
    return sorted(runs, key=lambda run: int(run.name[4:]) if run.name[4:].isdigit() else 0)


def ratio_curve(run: Path) -> tuple[list[int], list[float]]:
    """``(env steps, final / passive distance)`` of each evaluation of a run."""
    rows = ProgressLog.read(run / "progress.csv")
    return (
        [int(r["env_steps"]) for r in rows],
        [r["avg_final_distance"] / r["passive_distance"] for r in rows],
    )


def run_budget(run: Path) -> int:
    """The env steps a run was given (its ``--steps``), else the last it reached."""
    config = run / "config.json"
    steps = json.loads(config.read_text()).get("steps") if config.exists() else None
    return int(steps) if steps is not None else ratio_curve(run)[0][-1]


def summarize_groups(groups: list[Path], root: Path | None = None) -> dict:
    """Per group, in the CAI seeds' layout (``benchmarks/cai_rl_seeds.py``): ``seeds`` (per
    seed the value at the group's budget, the env steps it was evaluated at, whether the run
    stopped short of the budget) and ``at[budget]`` (:func:`seed_statistics` of those values,
    with ``n_partial``). The per-seed value map is called ``success`` as in the CAI file; here
    it holds the final distance / passive."""
    out = {}
    for group in groups:
        runs = seed_runs(group)
        if not runs:
            raise FileNotFoundError(
                f"{group} holds no seed<k>/ run with an evaluation: give a run group folder"
            )
        key = str(max(run_budget(run) for run in runs))
        seeds, values = [], []
        for run in runs:
            steps, ratios = ratio_curve(run)
            reached = [i for i, x in enumerate(steps) if x <= int(key)]
            i = reached[-1] if reached else len(steps) - 1
            seeds.append(
                {
                    "seed": int(run.name[4:]) if run.name[4:].isdigit() else run.name,
                    "last_env_steps": steps[-1],
                    "success": {key: ratios[i]},
                    "evaluated_at": {key: steps[i]},
                    "partial": {key: steps[i] < int(key)},
                }
            )
            values.append(ratios[i])
        stats = seed_statistics({key: values})[key]
        stats["n_partial"] = sum(entry["partial"][key] for entry in seeds)
        out[group.name] = {"path": portable_path(group, root), "seeds": seeds, "at": {key: stats}}
    return out
