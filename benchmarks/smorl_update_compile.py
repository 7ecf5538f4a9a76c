"""``examples/smorl.py --compile``: speed and numerics of the compiled SAC loss against eager.

The SMORL runs here are bounded by SAC updates (``benchmarks/smorl_update_speed.py``), and at
batch 256 an update is mostly per-op overhead of torchrl's ``SACLoss`` (the vmapped twin critics,
the functional parameter swaps), so ``--compile`` wraps the loss forward in ``torch.compile``.
This script builds the agent of ``examples/smorl.py`` for each policy, fills its buffer with real
``MultiObjectRearrange`` transitions, and then:

- **numerics**: on the same batch and the same parameters, the loss terms (actor, critic, alpha,
  entropy) and the parameter gradients of the eager and the compiled loss: the largest relative
  difference of a loss term, the largest absolute difference of a gradient entry, and the norm
  of the gradient difference over the gradient's norm (all parameters). The actor's sampled
  actions use the global RNG, so both are given the same seed (``--compile`` keeps eager's RNG
  stream, ``torch._inductor.config.fallback_random``);
- **speed**: the full update (sample + loss + backward + Adam + target update), eager and compiled
  alternated in ``--rounds`` rounds of ``--repeats`` updates, with the load average seen (the 2
  cores are shared; compare the two columns of one round, not figures across files);
- the compile time (the first calls, recompilations included).

Usage::

    python benchmarks/smorl_update_compile.py --n-objects 3 --batch-size 256

Writes ``benchmarks/results/smorl_update_speed_compile.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from functools import partial
from pathlib import Path

import torch

from torchrl_oc.smorl import SMORLAgent, parse_config, pretrain_data
from torchrl_oc.smorl.update_profiling import (
    compare_loss_gradients,
    fill_replay_buffer,
    ms_per_call,
    write_update_results,
)

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "smorl_update_speed_compile.json"


def update_with(agent, fn) -> None:
    """One ``Agent.update`` with ``fn`` as its loss forward (eager or compiled)."""
    agent._loss_terms = fn
    agent.update(1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-objects", type=int, default=3)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--policies", nargs="+", default=["attention", "flat"])
    parser.add_argument("--fill-steps", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--checks", type=int, default=3)
    parser.add_argument("--output", type=Path, default=OUT)
    args = parser.parse_args()
    torch.set_num_threads(1)
    results = []
    for policy in args.policies:
        argv = ["--policy", policy, "--n-objects", str(args.n_objects), "--pretrain-steps", "500"]
        cfg = parse_config([*argv, "--batch-size", str(args.batch_size), "--compile"])
        agent = SMORLAgent(cfg, pretrain_data(cfg))
        fill_replay_buffer(agent, cfg, args.fill_steps)
        compiled_fn = agent._loss_terms
        t0 = time.perf_counter()
        for _ in range(3):
            update_with(agent, compiled_fn)
        compile_s = time.perf_counter() - t0
        row = {"policy": policy, "batch_size": args.batch_size, "compile_s": round(compile_s, 1)}
        row.update(
            compare_loss_gradients((agent, agent.loss_terms), (agent, compiled_fn), args.checks)
        )
        rounds = []
        for _ in range(args.rounds):
            eager = ms_per_call(partial(update_with, agent, agent.loss_terms), args.repeats)
            compiled = ms_per_call(partial(update_with, agent, compiled_fn), args.repeats)
            rounds.append(
                {
                    "eager_update_ms": round(eager, 2),
                    "compiled_update_ms": round(compiled, 2),
                    "load_avg_1min": round(os.getloadavg()[0], 2),
                }
            )
        row["rounds"] = rounds
        # the first round may still recompile; the speed-up is taken over the later ones
        later = rounds[1:] or rounds
        row["speedup"] = round(
            sum(r["eager_update_ms"] for r in later) / sum(r["compiled_update_ms"] for r in later),
            2,
        )
        print(json.dumps(row), flush=True)
        results.append(row)
    write_update_results(
        args.output,
        "smorl_update_compile.py",
        args.n_objects,
        results,
        note="2 shared cores, one other job running (load_avg_1min); update = buffer sample "
        "+ relabel + SACLoss forward/backward + Adam + FlatSoftUpdate",
    )


if __name__ == "__main__":
    main()
