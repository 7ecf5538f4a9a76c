"""Multi-seed statistics of CAI RL run groups: success at 1,000 / 2,000 / 3,000 episodes, IQM.

Each RUN_GROUP is a folder ``<...>/<variant-or-preset>/`` holding ``seed<k>/progress.csv``
(``examples/cai_ddpg_her.py`` runs, collected by ``benchmarks/cai_rl_results.py``). For each
group this writes the per-seed success rate at each budget (the last evaluation reached where a
run stopped short, marked partial), the mean and the IQM with its 95 % stratified-bootstrap
interval over seeds (rliable, through :mod:`torchrl_oc.cai.multi_seed`), and the mean / IQM
curve with its interval band::

    python benchmarks/cai_rl_seeds.py benchmarks/results/cai_rl/FetchPickAndPlace/her-per-update-targets \\
        benchmarks/results/cai_rl/FetchPickAndPlace/all-cheap-m0.25-first8

Outputs ``seeds.json`` (with the host and the command) and ``seeds.png`` in ``--output``
(default ``benchmarks/results/cai_rl/FetchPickAndPlace``). ``--held-out-seeds 5 6 7`` names the
seeds no tuning saw: each group holding some also gets their statistics apart, and those of the
other (tuning) seeds.
"""

from __future__ import annotations

import argparse
import json
from functools import partial
from pathlib import Path

from torchrl_oc.utils.run_dir import portable_path

ROOT = Path(__file__).resolve().parents[1]
portable = partial(portable_path, root=ROOT, keep=2)
OUT = ROOT / "benchmarks" / "results" / "cai_rl" / "FetchPickAndPlace"


def plot(curves: dict[str, dict], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10, 5))
    colors = plt.get_cmap("tab20").colors
    for i, (name, curve) in enumerate(curves.items()):
        n = max(curve["n_seeds"])
        color = colors[i % len(colors)]
        several = n > 1  # a band and a bold line where there is more than one seed
        label = f"{name} ({n} seed{'s' if several else ''})"
        ax.plot(curve["episodes"], curve["iqm"], color=color, lw=2 if several else 0.9, label=label)
        if several:
            ax.fill_between(
                curve["episodes"], curve["iqm_low"], curve["iqm_high"], color=color, alpha=0.2
            )
            ax.plot(curve["episodes"], curve["mean"], "--", color=color, lw=0.8)
    ax.set_xlabel("training episodes")
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(
        f"{title}: success rate, IQM over seeds\ngroups of several seeds (bold): 95 % "
        "stratified-bootstrap band, mean dashed",
        fontsize=9,
    )
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("groups", type=Path, nargs="+", metavar="RUN_GROUP")
    parser.add_argument("--output", type=Path, default=OUT, help="folder for seeds.json/.png")
    parser.add_argument("--budgets", type=int, nargs="+", default=[1000, 2000, 3000])
    parser.add_argument("--reps", type=int, default=2000, help="bootstrap replications")
    parser.add_argument(
        "--curve-reps", type=int, default=500, help="bootstrap replications per curve point"
    )
    parser.add_argument("--title", default="FetchPickAndPlace")
    parser.add_argument(
        "--milestones",
        nargs="*",
        default=["object_lifted=0.2", "success_rate=0.9"],
        metavar="COLUMN=LEVEL",
        help="per seed, the first evaluation at which a progress.csv column reached a level",
    )
    parser.add_argument(
        "--held-out-seeds",
        type=int,
        nargs="*",
        default=[],
        metavar="K",
        help="seeds no tuning saw: their statistics are also given apart (and the others')",
    )
    args = parser.parse_args(argv)

    from torchrl_oc.cai.multi_seed import group_curve, summarize_group
    from torchrl_oc.utils.host import host_info

    try:
        milestones = {m.split("=")[0]: float(m.split("=")[1]) for m in args.milestones}
    except (IndexError, ValueError):
        parser.error(f"--milestones takes COLUMN=LEVEL pairs, got {args.milestones}")
    names = [g.resolve().name for g in args.groups]
    if len(set(names)) != len(names):
        parser.error(f"two RUN_GROUPs share a name: {names}")
    groups, curves = {}, {}
    for group in args.groups:
        try:
            summary = summarize_group(
                group,
                args.budgets,
                reps=args.reps,
                milestones=milestones,
                held_out=args.held_out_seeds,
            )
        except FileNotFoundError as err:
            parser.error(str(err))
        summary["path"] = portable(group)
        groups[summary.pop("name")] = summary
        curves[group.resolve().name] = group_curve(group, reps=args.curve_reps)
    command = " ".join(
        ["python benchmarks/cai_rl_seeds.py", *(portable(g) for g in args.groups)]
        + ["--output", portable(args.output), "--budgets", *map(str, args.budgets)]
        + ["--reps", str(args.reps), "--curve-reps", str(args.curve_reps)]
        + ["--title", repr(args.title), "--milestones", *args.milestones]
        + (["--held-out-seeds", *map(str, args.held_out_seeds)] if args.held_out_seeds else [])
    )
    result = {
        "command": command,
        "host": host_info(),
        "budgets": args.budgets,
        "statistic": "IQM over seeds, 95 % stratified-bootstrap interval (rliable), "
        f"{args.reps} replications ({args.curve_reps} per curve point), seed 0",
        "groups": groups,
        "curves": curves,
    }
    args.output.mkdir(parents=True, exist_ok=True)
    (args.output / "seeds.json").write_text(json.dumps(result, indent=1) + "\n")
    plot(curves, args.output / "seeds.png", args.title)
    for name, g in groups.items():
        cells = [
            f"{b}: IQM {s['iqm']:.2f} [{s['iqm_ci'][0]:.2f}, {s['iqm_ci'][1]:.2f}] "
            f"({s['n_seeds']} seeds, {s['n_partial']} partial)"
            for b, s in g["at"].items()
        ]
        print(f"{name}: " + "; ".join(cells))
        if "held_out" in g:
            for part in ("tuning", "held_out"):
                if part in g:
                    last = max(g[part]["at"], key=float)
                    s = g[part]["at"][last]
                    print(
                        f"  {part} seeds {g[part]['seeds']} at {last}: per seed "
                        f"{s['per_seed']}, IQM {s['iqm']:.2f} [{s['iqm_ci'][0]:.2f}, "
                        f"{s['iqm_ci'][1]:.2f}]"
                    )
        for entry in g["seeds"]:
            if entry.get("first_reaching"):
                print(f"  seed {entry['seed']}: first reaching {entry['first_reaching']}")
    return result


if __name__ == "__main__":
    main()
