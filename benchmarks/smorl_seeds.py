"""SMORL over seeds: per-seed final distance ratio, IQM and its 95 % bootstrap interval.

The protocol of the CAI seeds (Agarwal et al., NeurIPS 2021, https://arxiv.org/abs/2108.13264,
through :func:`torchrl_oc.metrics.seeds.seed_statistics`): each argument is a run group, a
folder ``<preset>/`` holding one run per seed (``seed<k>/`` with a ``progress.csv``, as
``examples/smorl.py --preset <preset> --seed K --logdir <root>/<preset>/seed<K>`` and
``benchmarks/smorl_results.py`` lay them out). A seed's value is the average final object
distance divided by the passive policy's on the same episodes at its last evaluation within the
group's budget (the runs' ``--steps``; ``progress.csv``; lower is better, 1 is passive)::

    python benchmarks/smorl_seeds.py benchmarks/results/smorl/gt_attention_3obj_reachable_rimclamp_350k \
        benchmarks/results/smorl/gt_flat_3obj_reachable_rimclamp_150k

Writes ``benchmarks/results/smorl/seeds.json`` in the layout of ``benchmarks/cai_rl_seeds.py``
(per group ``seeds``: each seed's value, where it was evaluated, whether it stopped short; and
``at[budget]``: the values, number of seeds, mean, IQM and its interval; with one seed the
interval is that value) and
``seeds.png`` (left: per-seed values and each group's IQM with its interval; right: each seed's
ratio over training, labelled by preset and seed).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from torchrl_oc.metrics.seeds import seed_statistics
from torchrl_oc.smorl.plot import run_label
from torchrl_oc.utils import ProgressLog
from torchrl_oc.utils.host import host_info

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "smorl"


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


def budget(run: Path) -> int:
    """The env steps a run was given (its ``--steps``), else the last it reached."""
    config = run / "config.json"
    steps = json.loads(config.read_text()).get("steps") if config.exists() else None
    return int(steps) if steps is not None else ratio_curve(run)[0][-1]


def collect(groups: list[Path]) -> dict:
    """Per group, in the CAI seeds' layout (``benchmarks/cai_rl_seeds.py``): ``seeds`` (per
    seed the value at the group's budget, the env steps it was evaluated at, whether the run
    stopped short of the budget) and ``at[budget]`` (:func:`seed_statistics` of those values,
    with ``n_partial``). The per-seed value map is called ``success`` as in the CAI file; here
    it holds the final distance / passive."""
    out = {}
    for group in groups:
        runs = seed_runs(group)
        if not runs:
            sys.exit(f"{group} holds no seed<k>/ run with an evaluation: give a run group folder")
        key = str(max(budget(run) for run in runs))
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
        out[group.name] = {"path": portable(group), "seeds": seeds, "at": {key: stats}}
    return out


def portable(path: Path) -> str:
    """``path`` relative to the repository, else ``$RUNS/<last two parts>``."""
    path = Path(path).resolve()
    try:
        return str(path.relative_to(ROOT))
    except ValueError:
        return "$RUNS/" + "/".join(path.parts[-2:])


def plot(groups: list[Path], stats: dict, output: Path) -> None:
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("groups", nargs="+", type=Path, help="run group folders (<preset>/)")
    parser.add_argument("--output", type=Path, default=OUT / "seeds.json")
    args = parser.parse_args()
    stats = collect(args.groups)
    out = {
        "command": "python benchmarks/smorl_seeds.py " + " ".join(portable(g) for g in args.groups),
        "host": host_info(),
        "metric": "average final object distance / the passive policy's at the last evaluation "
        "within the group's budget (env steps; progress.csv; lower is better); the per-seed "
        "'success' maps hold it, as in the CAI seeds' layout",
        "statistic": "IQM over seeds, 95 % stratified-bootstrap interval (rliable), 2000 "
        "replications, seed 0; with one seed the interval is that seed's value",
        "groups": stats,
    }
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(out, indent=1) + "\n")
    plot(args.groups, stats, args.output.with_suffix(".png"))
    print(json.dumps(stats, indent=1))


if __name__ == "__main__":
    main()
