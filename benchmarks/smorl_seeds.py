"""SMORL over seeds: per-seed final distance ratio, IQM and its 95 % bootstrap interval.

The protocol of the CAI seeds (Agarwal et al., NeurIPS 2021, https://arxiv.org/abs/2108.13264,
through :func:`torchrl_oc.metrics.seeds.seed_statistics`): each argument is a run group, a
folder ``<preset>/`` holding one run per seed (``seed<k>/`` with a ``progress.csv``, as
``examples/smorl.py --preset <preset> --seed K --logdir <root>/<preset>/seed<K>`` and
``benchmarks/smorl_results.py`` lay them out). A seed's value is its final evaluation's average
final object distance divided by the passive policy's on the same episodes (``progress.csv``'s
last row; lower is better, 1 is passive)::

    python benchmarks/smorl_seeds.py benchmarks/results/smorl/gt_attention_3obj_reachable_rimclamp_350k \
        benchmarks/results/smorl/gt_flat_3obj_reachable_rimclamp_150k

Writes ``benchmarks/results/smorl/seeds.json`` (per group: the per-seed values and env steps,
the number of seeds, mean, IQM and its interval; with one seed the interval is that value) and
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


def collect(groups: list[Path]) -> dict:
    """Per group: its runs' final ratios and statistics (:func:`seed_statistics`)."""
    values, details = {}, {}
    for group in groups:
        runs = seed_runs(group)
        if not runs:
            sys.exit(f"{group} holds no seed<k>/ run with an evaluation: give a run group folder")
        curves = [ratio_curve(run) for run in runs]
        values[group.name] = [ratios[-1] for _, ratios in curves]
        details[group.name] = {
            "seeds": [run.name for run in runs],
            "final_env_steps": [steps[-1] for steps, _ in curves],
            "eval_episodes": [
                int(json.loads((run / "config.json").read_text()).get("eval_episodes", 0))
                if (run / "config.json").exists()
                else None
                for run in runs
            ],
        }
    stats = seed_statistics(values)
    return {name: {**details[name], **stats[name]} for name in values}


def plot(groups: list[Path], stats: dict, output: Path) -> None:
    fig = Figure(figsize=(12, 4.8))
    left, right = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1, 1.4]})
    names = list(stats)
    for i, name in enumerate(names):
        s = stats[name]
        jitter = np.linspace(-0.15, 0.15, len(s["per_seed"])) if len(s["per_seed"]) > 1 else [0]
        for dx, value, seed in zip(jitter, s["per_seed"], s["seeds"]):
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
    left.set_xticks(range(len(names)), [f"{n}\n({stats[n]['n_seeds']} seed(s))" for n in names],
                    rotation=20, ha="right", fontsize=6)  # fmt: skip
    left.set(ylabel="final distance / passive", title="final evaluation, per seed")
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
        "command": "python benchmarks/smorl_seeds.py " + " ".join(sys.argv[1:]),
        "host": host_info(),
        "metric": "final evaluation's average final object distance / the passive policy's "
        "(progress.csv's last row; lower is better)",
        "statistics": "IQM with a 95 % stratified-bootstrap interval over seeds (rliable, 2000 "
        "replications); with one seed the interval is that seed's value",
        "groups": stats,
    }
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(out, indent=1) + "\n")
    plot(args.groups, stats, args.output.with_suffix(".png"))
    print(json.dumps(stats, indent=1))


if __name__ == "__main__":
    main()
