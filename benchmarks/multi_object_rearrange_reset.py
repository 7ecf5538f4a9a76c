"""Cost of a MultiObjectRearrange reset with the gripper's fixed start and with ``hand_start="random"``.

A random start drives the arm to the sampled xy (300 physics substeps) before the pucks are
put down; this times ``env.reset()`` for both, alternated in ``--rounds`` rounds of
``--resets`` resets (one process, one thread; the 1-minute load average is recorded, since the
machine's cores are shared), next to one env step for scale::

    .venv/bin/python benchmarks/multi_object_rearrange_reset.py

Writes ``benchmarks/results/multi_object_rearrange_reset.json``.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import torch

from torchrl_oc.envs.multi_object_rearrange import MultiObjectRearrangeEnv
from torchrl_oc.utils.host import host_info

OUT = Path(__file__).resolve().parent / "results" / "multi_object_rearrange_reset.json"


def timed_ms(fn, repeats: int) -> float:
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - start) / repeats * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-objects", type=int, default=3)
    parser.add_argument("--resets", type=int, default=50)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--output", type=Path, default=OUT)
    args = parser.parse_args()
    torch.set_num_threads(1)
    envs = {k: MultiObjectRearrangeEnv(args.n_objects, hand_start=k) for k in ("fixed", "random")}
    for env in envs.values():
        env.set_seed(0)
        env.reset()
    rounds = []
    for _ in range(args.rounds):
        row = {f"{k}_reset_ms": round(timed_ms(e.reset, args.resets), 2) for k, e in envs.items()}
        fixed = envs["fixed"]
        td = fixed.reset().set("action", torch.zeros(2))
        row["step_ms"] = round(timed_ms(functools.partial(fixed.step, td), args.resets), 2)
        row["load_avg_1min"] = round(os.getloadavg()[0], 2)
        rounds.append(row)
        print(json.dumps(row), flush=True)
    for env in envs.values():
        env.close()
    median = {k: statistics.median(r[k] for r in rounds) for k in rounds[0] if k != "load_avg_1min"}
    out = {
        "host": host_info(),
        "command": "python benchmarks/multi_object_rearrange_reset.py " + " ".join(sys.argv[1:]),
        "machine": {"cpu_count": os.cpu_count(), "threads": 1, "python": platform.python_version()},
        "n_objects": args.n_objects,
        "rounds": rounds,
        "median": median,
    }
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
