"""``examples/smorl.py --precision bf16``: speed and numerics of the SAC update under bf16 autocast.

The SMORL runs here are bounded by SAC updates, and the reference batch (2048) costs ~8x the
batch of 256 the runs use (``benchmarks/smorl_update_speed.py``). This CPU has AMX, which runs
bf16 matrix products fast, so ``--precision bf16`` runs the SAC loss forward (and so its backward) under
``torch.autocast("cpu", dtype=torch.bfloat16)``. This script builds two agents of
``examples/smorl.py`` (the same config, one with ``--precision bf16``; ``--compile`` for both unless
``--eager``) with the same parameters and one replay buffer of real ``MultiObjectRearrange``
transitions, and per batch size:

- **numerics**: on the same batch, parameters and actor noise, the loss terms (actor, critic,
  alpha, entropy) and the parameter gradients of bf16 against fp32: the largest relative
  difference of a loss term and the norm of the gradient difference over the fp32 gradient's
  norm (all parameters);
- **speed**: the full update (sample + relabel + loss + backward + Adam + target update), fp32
  and bf16 alternated in ``--rounds`` rounds of ``--repeats`` updates, with the load average
  seen (compare the two columns of one round).

Usage::

    python benchmarks/smorl_update_bf16.py --n-objects 3 --batch-sizes 256 512 2048

Writes ``benchmarks/results/smorl_update_bf16.json``.
"""

from __future__ import annotations

import argparse
import json
import os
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
OUT = ROOT / "benchmarks" / "results" / "smorl_update_bf16.json"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-objects", type=int, default=3)
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[256, 512, 2048])
    parser.add_argument("--eager", action="store_true", help="time eager updates, not compiled")
    parser.add_argument("--fill-steps", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--checks", type=int, default=3)
    parser.add_argument("--output", type=Path, default=OUT)
    args = parser.parse_args()
    torch.set_num_threads(1)
    argv = ["--n-objects", str(args.n_objects), "--pretrain-steps", "500"]
    argv += [] if args.eager else ["--compile"]
    cfg = parse_config([*argv, "--batch-size", str(args.batch_sizes[0]), "--precision", "fp32"])
    fp32 = SMORLAgent(cfg, pretrain_data(cfg))
    fill_replay_buffer(fp32, cfg, args.fill_steps)
    cfg_bf16 = parse_config(
        [*argv, "--batch-size", str(args.batch_sizes[0]), "--precision", "bf16"]
    )
    bf16 = SMORLAgent(cfg_bf16, pretrain_data(cfg_bf16))
    bf16.rb = fp32.rb  # one buffer: the same batches
    results = []
    for batch_size in args.batch_sizes:
        fp32.rb._batch_size = batch_size
        for agent in (fp32, bf16):
            agent.update(3)  # compiles for this batch size
        row = {"batch_size": batch_size, "compiled": not args.eager}
        bf16.loss.load_state_dict(fp32.loss.state_dict())  # the same parameters
        pairs = ((fp32, fp32._loss_terms), (bf16, bf16._loss_terms))
        row.update(compare_loss_gradients(*pairs, args.checks))
        rounds = []
        for _ in range(args.rounds):
            fp32_ms = ms_per_call(partial(fp32.update, 1), args.repeats)
            bf16_ms = ms_per_call(partial(bf16.update, 1), args.repeats)
            rounds.append(
                {
                    "fp32_update_ms": round(fp32_ms, 2),
                    "bf16_update_ms": round(bf16_ms, 2),
                    "load_avg_1min": round(os.getloadavg()[0], 2),
                }
            )
        row["rounds"] = rounds
        later = rounds[1:] or rounds  # the first round may still recompile
        row["speedup"] = round(
            sum(r["fp32_update_ms"] for r in later) / sum(r["bf16_update_ms"] for r in later), 2
        )
        print(json.dumps(row), flush=True)
        results.append(row)
    write_update_results(
        args.output,
        "smorl_update_bf16.py",
        args.n_objects,
        results,
        note="attention policy; 2 shared cores (load_avg_1min); update = buffer sample + relabel "
        "+ SACLoss forward/backward + Adam + FlatSoftUpdate; bf16 = the loss forward under CPU "
        "bf16 autocast, parameters and Adam in fp32",
    )


if __name__ == "__main__":
    main()
