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
from pathlib import Path

from torchrl_oc.smorl.multi_seed import summarize_groups
from torchrl_oc.smorl.plot import plot_seed_groups
from torchrl_oc.utils.host import host_info
from torchrl_oc.utils.run_dir import portable_path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "smorl"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("groups", nargs="+", type=Path, help="run group folders (<preset>/)")
    parser.add_argument("--output", type=Path, default=OUT / "seeds.json")
    args = parser.parse_args()
    stats = summarize_groups(args.groups, ROOT)
    out = {
        "command": "python benchmarks/smorl_seeds.py "
        + " ".join(portable_path(g, ROOT) for g in args.groups),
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
    plot_seed_groups(args.groups, stats, args.output.with_suffix(".png"))
    print(json.dumps(stats, indent=1))


if __name__ == "__main__":
    main()
