"""Cost of one SAC update of examples/smorl.py: goal attention vs flat networks, by batch size.

SMORL runs on these machines are bounded by SAC updates, not by env steps (REFERENCE.md §2). This
builds the agent of ``examples/smorl.py`` (torchrl ``SACLoss`` with twin critics, ``SoftUpdate``
after each update, one Adam over all parameters), fills its replay buffer with real
``MultiObjectRearrange`` transitions (random actions, the training env: imagined goals and the
matching reward for ``attention``, 50-step episodes for ``flat``), and times, per batch size,
the full update (buffer sample with relabelling + loss + backward + Adam + target update) and
the sample alone, on one thread::

    python benchmarks/smorl_update_speed.py --n-objects 3 --batch-sizes 64 128 256 512

Writes ``benchmarks/results/smorl_update_speed.json`` with the load average seen, since the
machine's 2 cores are shared with other jobs (the figures are slower than on an idle machine).
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import time
from pathlib import Path

import torch

from torchrl_oc.smorl import SMORLAgent, parse_config, pretrain_data
from torchrl_oc.smorl.update_profiling import (
    fill_replay_buffer,
    ms_per_call,
    write_update_results,
)

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "smorl_update_speed.json"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-objects", type=int, default=3)
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[64, 128, 256, 512])
    parser.add_argument("--policies", nargs="+", default=["attention", "flat"])
    parser.add_argument("--fill-steps", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--output", type=Path, default=OUT)
    args = parser.parse_args()
    torch.set_num_threads(1)
    results = []
    for policy in args.policies:
        base = ["--policy", policy, "--n-objects", str(args.n_objects), "--pretrain-steps", "500"]
        cfg = parse_config([*base, "--batch-size", str(args.batch_sizes[0])])
        agent = SMORLAgent(cfg, pretrain_data(cfg))
        t0 = time.perf_counter()
        fill_replay_buffer(agent, cfg, args.fill_steps)
        fill_s = time.perf_counter() - t0
        n_params = sum(p.numel() for p in agent.loss.parameters())
        for batch in args.batch_sizes:
            agent.rb._batch_size = batch
            agent.update(3)  # warm-up
            load = os.getloadavg()[0]
            update_ms = ms_per_call(functools.partial(agent.update, 1), args.repeats)
            sample_ms = ms_per_call(agent.rb.sample, args.repeats)
            row = {
                "policy": policy,
                "batch_size": batch,
                "update_ms": round(update_ms, 2),
                "sample_ms": round(sample_ms, 2),
                "load_avg_1min": round(load, 2),
                "loss_parameters": n_params,
                "fill_env_steps_per_s": round(len(agent.rb) / fill_s, 1),
            }
            print(json.dumps(row), flush=True)
            results.append(row)
    write_update_results(
        args.output,
        "smorl_update_speed.py",
        args.n_objects,
        results,
        note="2 shared cores: other jobs ran at the same time (load_avg_1min); SAC update = "
        "buffer sample + relabel + SACLoss forward/backward + Adam + SoftUpdate",
    )


if __name__ == "__main__":
    main()
