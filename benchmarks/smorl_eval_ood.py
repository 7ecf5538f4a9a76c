"""Evaluate a trained SMORL policy (a checkpoint of examples/smorl.py) on other numbers of objects.

SMORL's attention policy reads any number of slots, so a policy trained with N objects can be
tested by composition with M != N objects (the paper: a 2-object policy does as well on 1 object
as one trained on 1). This rebuilds the run's agent from its ``config.json``, loads the
checkpoint's networks and runs :class:`~torchrl_oc.smorl.SubgoalComposer` episodes on each
``--eval-n-objects``::

    python benchmarks/smorl_eval_ood.py $RUNS/smorl/gt_attention_2obj/seed0 \
        --eval-n-objects 1 2 3 --episodes 20

Writes ``ood.json`` into the run directory (and prints it): per number of objects the average
final distance, the passive distance, their ratio and the success rate. With
``--full-attempts`` every attempt gets its H steps even once its sub-goal is solved, as in the
authors' code (``SubgoalComposer(stop_when_solved=False)``); that writes
``ood_full_attempts.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import torch

from torchrl_oc.smorl import SMORLEvaluator
from torchrl_oc.smorl.saved_run import load_run_agent
from torchrl_oc.utils.host import host_info


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--eval-n-objects", type=int, nargs="+", default=[1, 2, 3])
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument(
        "--full-attempts",
        action="store_true",
        help="H steps per attempt, solved or not (the authors' evaluation); ood_full_attempts.json",
    )
    args = parser.parse_args()
    torch.set_num_threads(1)
    cfg, agent, state = load_run_agent(args.run_dir)
    results = {}
    for n in args.eval_n_objects:
        eval_cfg = dataclasses.replace(
            cfg,
            eval_n_objects=n,
            eval_episodes=args.episodes,
            eval_stop_when_solved=not args.full_attempts,
        )
        evaluator = SMORLEvaluator(eval_cfg, agent)
        ev = evaluator(int(state["run"]["env_steps"]))
        evaluator.close()
        ev["ratio_to_passive"] = ev["avg_final_distance"] / ev["passive_distance"]
        results[str(n)] = ev
        print(n, json.dumps(ev), flush=True)
    out = {
        "command": "python benchmarks/smorl_eval_ood.py " + " ".join(sys.argv[1:]),
        "host": host_info(),
        "trained_n_objects": cfg.n_objects,
        "stop_when_solved": not args.full_attempts,
        "checkpoint_env_steps": int(state["run"]["env_steps"]),
        "checkpoint_updates": int(state["run"]["updates"]),
        "results": results,
    }
    name = "ood_full_attempts.json" if args.full_attempts else "ood.json"
    (args.run_dir / name).write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
