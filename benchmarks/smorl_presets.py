"""Write ``examples/presets/smorl/<name>.json`` for the committed headline SMORL runs.

A preset is the config of one run in ``benchmarks/results/smorl/<name>/seed<k>/``, read from its
``config.json`` (the options it ran with; those newer than the run take the values that give
its behaviour: no rim clamp before the env had it, fp32 before ``--precision``), less what
belongs to one run and not to the experiment (seed, logdir, resume, progress bar, workers).
Only the options that differ from :class:`~torchrl_oc.smorl.SMORLConfig`'s defaults are
written, and the budget ones always. ``python examples/smorl.py --preset NAME --seed K
--logdir DIR`` then reruns it::

    python benchmarks/smorl_presets.py            # the headline runs below
    python benchmarks/smorl_presets.py NAME ...   # other committed runs

The description comes from the run's last evaluation in its ``progress.csv``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

from torchrl_oc.smorl import SMORLConfig
from torchrl_oc.smorl import parse_config as parse_smorl_config
from torchrl_oc.utils import ProgressLog
from torchrl_oc.utils.run_dir import saved_config_argv

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "smorl"
OUT = ROOT / "examples" / "presets" / "smorl"
#: the runs the README's SMORL row and benchmarks/results/smorl/README.md report
HEADLINE = (
    "gt_attention_1obj_80k",
    "gt_attention_1obj_rimclamp_60k",
    "gt_attention_1obj_rimclamp_bf16_60k",
    "gt_attention_2obj_70k",
    "gt_attention_3obj_reachable_rimclamp_150k",
    "gt_attention_3obj_reachable_rimclamp_250k",
    "gt_attention_3obj_reachable_rimclamp_350k",
    "gt_attention_3obj_reachable_rimclamp_b512_150k",
    "gt_flat_3obj_reachable_rimclamp_150k",
    "slots_attention_1obj_objects_perobject_120k",
    "slots_attention_2obj_rimclamp_objects_perobject_scalornet_150k",
    "slots_attention_2obj_rimclamp_objects_perobject_hold20_scalornet_150k",
)
#: options of one run, not of the experiment
PER_RUN = {"seed", "logdir", "resume", "progress", "num_workers", "init_from", "threads"}
#: always written: the budget
BUDGET = ("steps", "eval_every", "eval_episodes", "checkpoint_every", "warmup_steps")


def preset(run_dir: Path) -> dict:
    """``{"description", "config"}`` of the run in ``run_dir``."""
    saved = json.loads((run_dir / "config.json").read_text())
    saved.setdefault("rim_clamp", "False")  # runs before the env's rim fix
    if "precision" not in saved:  # runs before --precision: --bf16 or fp32
        saved["precision"] = "bf16" if saved.get("bf16") == "True" else "fp32"
    cfg = parse_smorl_config(saved_config_argv(SMORLConfig, saved))
    default = SMORLConfig()
    config = {}
    for field in dataclasses.fields(SMORLConfig):
        value, base = getattr(cfg, field.name), getattr(default, field.name)
        if field.name in PER_RUN or (value == base and field.name not in BUDGET):
            continue
        config[field.name] = str(value) if isinstance(value, Path) else value
    rows = ProgressLog.read(run_dir / "progress.csv")
    last = rows[-1]
    what = "visual" if cfg.representation == "slots" else "ground-truth"
    policy = "flat SAC + HER" if cfg.policy == "flat" else "SMORL (goal attention)"
    description = (
        f"{policy}, {what} slots, {cfg.n_objects} object{'s' * (cfg.n_objects > 1)}, "
        f"{cfg.steps:,} env steps (committed run {run_dir.relative_to(ROOT)}: final distance "
        f"{last['avg_final_distance'] / last['passive_distance']:.2f} of passive at "
        f"{int(last['env_steps']):,} env steps over {cfg.eval_episodes} episodes)"
    )
    return {"description": description, "config": config}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", default=list(HEADLINE))
    args = parser.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    for name in args.names:
        runs = sorted((RESULTS / name).glob("seed*"))
        if not runs:
            sys.exit(f"no committed run {RESULTS / name}/seed*: collect it first")
        data = preset(runs[0])
        (OUT / f"{name}.json").write_text(json.dumps(data, indent=2) + "\n")
        print(f"{name}: {len(data['config'])} options")


if __name__ == "__main__":
    main()
