"""Collect the SMORL runs of examples/smorl.py into benchmarks/results/smorl/.

The runs are long and live outside the repository (checkpoints stay out of git)::

    python examples/smorl.py --n-objects 3 --logdir $RUNS/smorl/gt_attention_3obj/seed0
    python benchmarks/smorl_results.py $RUNS/smorl [more roots ...]

The runs collected before live on in ``benchmarks/results/smorl/``: pass it as a root too
(``python benchmarks/smorl_results.py benchmarks/results/smorl $RUNS/new``) to keep
them in ``summary.json`` on a machine that no longer has their run directories.

Absolute paths in the copied ``command.txt`` / ``config.json`` (``--logdir``, ``--init-from``)
are written as ``$RUNS/<root's name>/...`` (:func:`relative_paths`): no machine paths are committed.

For every run directory found (``<root>/<name>/seed<k>/`` with a ``progress.csv``) this copies
``progress.csv``, ``progress.png``, ``config.json``, ``command.txt`` (and ``summary.json`` of a
finished run, ``ood.json`` (and ``ood_full_attempts.json``) of ``benchmarks/smorl_eval_ood.py``, ``eval_trace.json`` (and
``eval_trace_stochastic.json``, ``eval_trace_authors.json``) of ``benchmarks/smorl_eval_trace.py`` and ``training_subgoals.json`` of
``benchmarks/smorl_training_subgoals.py`` where present) to ``benchmarks/results/smorl/<representation>_<policy>_<n>obj/seed<k>/`` (the
folder name comes from the run's ``config.json``; ``_h<H>`` is added for a ``--horizon`` other
than the mode's default, ``_concat`` for the no-attention ablation (``--aggregation concat``), ``_handrandom`` for
``--hand-start random``, ``_<workspace>`` for ``--workspace reachable`` or ``inset``, ``_rimclamp`` for
the runs made since MultiObjectRearrange sets pucks squeezed into a rim back (``--rim-clamp``, the
default since 2026-12-21), ``_objects`` for visual
runs with ``--slot-presence objects`` (the visual runs before the option counted every slot as
present: ``area``), ``_perobject`` for ``--goal-density per_object``, ``_hold<n>`` for
``--slot-permanence n``, ``_scalornet`` for the authors' SCALOR network and SAC settings
(:data:`SCALOR_NETWORK`), ``_chain`` (``_chain<k>``) for
``--chain-subgoals 0`` (``k``), ``_b<n>`` for a batch size other than 256, ``_init`` for a run
started from another run's networks (``--init-from``), ``_bf16`` for ``--bf16``,
``_<k>k`` for a budget other than the first runs' 30,000 env steps, and ``_eval<m>obj`` when it
was evaluated on another number of objects), draws one overlay PNG per number of training
objects with the
passive-policy lines (:func:`torchrl_oc.smorl.plot.plot_distance_runs`) and writes
``benchmarks/results/smorl/summary.json`` (with the host that collected them): per run the env
steps reached (a run short of its
``--steps`` is marked partial), the updates, the last and best average final distance, the
passive distance, their ratio (the target: <= 0.5 for GT SMORL on 3 objects), the last success
rate, env steps/s and updates/s.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import sys
from pathlib import Path

from torchrl_oc.smorl.plot import plot_distance_runs
from torchrl_oc.utils import ProgressLog
from torchrl_oc.utils.host import host_info
from torchrl_oc.utils.run_dir import portable_path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "smorl"
FILES = (
    "progress.csv",
    "progress.png",
    "config.json",
    "command.txt",
    "summary.json",
    "ood.json",
    "ood_full_attempts.json",
    "eval_trace.json",
    "eval_trace_stochastic.json",
    "eval_trace_authors.json",
    "training_subgoals.json",
)


def slot_presence(config: dict) -> str | None:
    """``--slot-presence`` of a visual run (the runs before the option counted every slot)."""
    if config["representation"] != "slots":
        return None
    return config.get("slot_presence", "area")


#: The authors' network and SAC settings for SCALOR slots, 2 objects (martius-lab/SMORL
#: ``rlkit/settings/smorl/scalor_rearrange_2_object.py``): one attention head of size 32 plus 3
#: input-independent queries, policy MLP 3 x 128, discount 0.925, learning rate 5e-4.
SCALOR_NETWORK = {
    "num_heads": 1,
    "head_dim": 32,
    "learned_queries": 3,
    "policy_depth": 3,
    "gamma": 0.925,
    "lr": 0.0005,
}


def uses_bf16(config: dict) -> bool:
    """Whether a run's SAC loss ran under bf16 autocast: ``--bf16`` (the runs before
    ``--precision``), ``--precision bf16``, or ``--precision auto`` on a host with native bf16
    (the ``precision`` its ``summary.json`` records)."""
    if str(config.get("bf16", False)) == "True" or config.get("precision") == "bf16":
        return True
    return config.get("precision") == "auto" and config.get("_resolved_precision") == "bf16"


def scalor_network(config: dict) -> bool:
    """Whether a run used :data:`SCALOR_NETWORK` (the runs before 2026-12-22 did not)."""
    return all(
        key in config and float(config[key]) == float(value)
        for key, value in SCALOR_NETWORK.items()
    )


#: flags a run of a preset may add without changing what the preset reproduces
_PRESET_RUN_FLAGS = {"--seed", "--logdir", "--no-progress", "--progress", "--resume"}


def preset_of(command: str) -> str | None:
    """The preset a run's ``command.txt`` ran unchanged (``--preset NAME`` plus only
    :data:`_PRESET_RUN_FLAGS`), else None.

    >>> preset_of("python examples/smorl.py --preset authors --seed 0 --logdir x --no-progress")
    'authors'
    >>> preset_of("python examples/smorl.py --preset authors --steps 10") is None
    True
    """
    words = command.split()
    if "--preset" not in words:
        return None
    i = words.index("--preset")
    rest = words[:i] + words[i + 2 :]
    flags = {w for w in rest if w.startswith("--")}
    return words[i + 1] if flags <= _PRESET_RUN_FLAGS else None


def run_name(config: dict) -> str:
    """The results folder of a run: its preset's name when it ran one unchanged
    (``config["_preset"]``, from :func:`read_config`), else a name built from its options."""
    if config.get("_preset"):
        return config["_preset"]
    name = f"{config['representation']}_{config['policy']}_{config['n_objects']}obj"
    if int(config.get("horizon", 0)):  # a sub-goal horizon other than the mode's default
        name += f"_h{int(config['horizon'])}"
    if config.get("aggregation", "attention") != "attention":
        name += f"_{config['aggregation']}"
    if config.get("hand_start", "fixed") != "fixed":
        name += f"_hand{config['hand_start']}"
    if config.get("workspace", "table") != "table":
        name += f"_{config['workspace']}"
    if str(config.get("rim_clamp", False)) == "True":  # runs since the env's rim fix
        name += "_rimclamp"
    if config["representation"] == "slots" and slot_presence(config) != "area":
        name += f"_{slot_presence(config)}"
    if config.get("goal_density", "pooled") == "per_object":
        name += "_perobject"
    elif config.get("goal_density", "pooled") != "pooled":
        name += f"_{config['goal_density']}"
    if int(config.get("slot_permanence", 0)):  # occluded slots held (SlotPermanence)
        name += f"_hold{int(config['slot_permanence'])}"
    if scalor_network(config):
        name += "_scalornet"
    chain = int(config.get("chain_subgoals", 1))
    if chain != 1:  # training sub-goals per physical reset; 0: 2N - 1
        name += "_chain" if chain == 0 else f"_chain{chain}"
    if int(config.get("batch_size", 256)) != 256:  # every run before 2026-12-22 used 256
        name += f"_b{int(config['batch_size'])}"
    if config.get("init_from"):  # it started from another run's networks
        name += "_init"
    if uses_bf16(config):  # the SAC loss under bf16 autocast
        name += "_bf16"
    if int(config["steps"]) != 30000:  # the budget of the first runs
        name += f"_{int(config['steps']) // 1000}k"
    eval_n = int(config.get("eval_n_objects", 0))
    if eval_n and eval_n != int(config["n_objects"]):
        name += f"_eval{eval_n}obj"
    return name


def relative_paths(text: str, roots: list[Path]) -> str:
    """``text`` with each absolute path outside the repository written as ``$RUNS/...``.

    A path under one of ``roots`` becomes ``$RUNS/<root's name>/...``; another one under a
    folder named ``*runs`` (``~/torchrl_oc_runs/...``) ``$RUNS/...`` after it; one inside the
    repository is made relative to it; any other keeps its last three parts.

    Examples:
        >>> relative_paths("--logdir /root/torchrl_oc_runs/smorl_v9/gt/seed0 --x 1", [])
        '--logdir $RUNS/smorl_v9/gt/seed0 --x 1'
        >>> relative_paths('"logdir": "/data/new/gt/seed1"', [Path("/data/new")])
        '"logdir": "$RUNS/new/gt/seed1"'
    """

    def fix(match: re.Match) -> str:
        path = Path(match.group(0))
        for root in roots:
            root = root.resolve()
            if path.is_relative_to(root):
                return "$RUNS/" + str(path.relative_to(root.parent))
        if path.is_relative_to(ROOT):
            return str(path.relative_to(ROOT))
        parts = path.parts
        marks = [i for i, part in enumerate(parts) if part.endswith("runs")]
        rest = parts[marks[-1] + 1 :] if marks else parts[-3:]
        return "$RUNS/" + "/".join(rest)

    return re.sub(r"(?<![\w$.~])/[^\s\"',]+", fix, text)


def read_config(run_dir: Path) -> dict:
    """A run's ``config.json``, with the precision its ``summary.json`` says it ran in."""
    config = json.loads((run_dir / "config.json").read_text())
    if (run_dir / "command.txt").exists():
        config["_preset"] = preset_of((run_dir / "command.txt").read_text())
    if (run_dir / "summary.json").exists():
        resolved = json.loads((run_dir / "summary.json").read_text()).get("precision")
        if resolved is not None:
            config["_resolved_precision"] = resolved
    return config


def summarize(run_dir: Path) -> dict:
    rows = ProgressLog.read(run_dir / "progress.csv")
    config = read_config(run_dir)
    target = int(config["steps"])
    last = rows[-1] if rows else {}
    steps = int(last.get("env_steps", 0))
    passive = sum(r["passive_distance"] for r in rows) / len(rows) if rows else None
    best = min((r["avg_final_distance"] for r in rows), default=None)
    return {
        "name": run_name(config),
        "representation": config["representation"],
        "policy": config["policy"],
        "aggregation": config.get("aggregation", "attention")
        if config["policy"] == "attention"
        else None,
        "n_objects": int(config["n_objects"]),
        "eval_n_objects": int(config.get("eval_n_objects", 0)) or int(config["n_objects"]),
        "seed": int(config["seed"]),
        "target_env_steps": target,
        "env_steps": steps,
        "partial": steps < target,
        "updates": int(last.get("updates", 0)),
        "batch_size": int(config["batch_size"]),
        "utd": float(config["utd"]),
        # runs before the option existed used MultiObjectRearrange's default, Fetch's 0.05 m
        "action_scale": float(config.get("action_scale", 0.05)),
        "workspace": config.get("workspace", "table"),
        # runs before the env's rim fix (2026-12-21) let the gripper push pucks through the rims
        "rim_clamp": str(config.get("rim_clamp", False)) == "True",
        "slot_presence": slot_presence(config),
        "goal_density": config.get("goal_density", "pooled"),
        "slot_permanence": int(config.get("slot_permanence", 0)),
        "scalor_network": scalor_network(config),
        "init_from": config.get("init_from") or None,
        "bf16": uses_bf16(config),
        "compiled": config.get("compile", "False") == "True",
        "eval_episodes": int(config["eval_episodes"]),
        "last_avg_final_distance": last.get("avg_final_distance"),
        "last_passive_distance": last.get("passive_distance"),
        "last_ratio_to_passive": last["avg_final_distance"] / last["passive_distance"]
        if rows
        else None,
        "best_avg_final_distance": best,
        "ratio_to_passive_per_eval": [
            [int(r["env_steps"]), round(r["avg_final_distance"] / r["passive_distance"], 4)]
            for r in rows
        ],
        "mean_passive_distance": passive,
        "last_success_rate": last.get("success_rate"),
        "env_steps_per_s": last.get("env_steps_per_s"),
        "updates_per_s": last.get("updates_per_s"),
        "wall_time_s": last.get("wall_time_s"),
        "command": (run_dir / "command.txt").read_text().strip()
        if (run_dir / "command.txt").exists()
        else None,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("roots", type=Path, nargs="+", help="folders holding <name>/seed<k>/ runs")
    parser.add_argument("--output", type=Path, default=OUT)
    args = parser.parse_args()
    runs = sorted(p.parent for root in args.roots for p in root.glob("*/seed*/progress.csv"))
    if not runs:
        sys.exit(f"No runs (<name>/seed<k>/progress.csv) under {args.roots}.")
    names = [(run_name(read_config(r)), r.name) for r in runs]
    # a run found both where it ran and as its copy in the output: collect it from where it ran
    copies = {(args.output / n / seed).resolve() for n, seed in names}
    sources = {n for n, r in zip(names, runs) if r.resolve() not in copies}
    keep = [(n, r) for n, r in zip(names, runs) if r.resolve() not in copies or n not in sources]
    names, runs = [n for n, _ in keep], [r for _, r in keep]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        sys.exit(f"Several runs would be copied to the same folder: {twice}; collect one of each.")
    summaries = []
    by_objects: dict[str, list[Path]] = {}
    for run in runs:
        if not ProgressLog.read(run / "progress.csv"):
            continue  # started, no evaluation yet
        config = read_config(run)
        dest = args.output / run_name(config) / run.name
        dest.mkdir(parents=True, exist_ok=True)
        for name in FILES:  # nothing to copy for a run already collected (a root may be OUT)
            if (run / name).exists() and run.resolve() != dest.resolve():
                shutil.copy2(run / name, dest / name)
        for name in ("command.txt", "config.json"):  # no machine paths in committed files
            if (dest / name).exists():
                text = (dest / name).read_text()
                (dest / name).write_text(relative_paths(text, args.roots))
        summaries.append(summarize(dest))
        n = config.get("eval_n_objects", "0")
        n = config["n_objects"] if n in ("0", 0) else n
        by_objects.setdefault(f"{config['mode']}_{n}obj", []).append(dest)
    for key, dirs in by_objects.items():
        plot_distance_runs(dirs, args.output / f"{key}_distance.png", title=f"{key}: evaluation")
    result = {
        "command": "python benchmarks/smorl_results.py "
        + " ".join(
            portable_path(a, root=ROOT, keep=1) if Path(a).is_dir() else a for a in sys.argv[1:]
        ),
        "host": host_info(),
        "runs": summaries,
    }
    (args.output / "summary.json").write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
