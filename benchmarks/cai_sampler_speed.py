"""Does CAI-prioritized replay slow down sampling? CAIPrioritizedSampler vs RandomSampler.

Claim (issue 7): ranking 10,000 episodes must not show up in the per-update time. Setup: a full
``LazyTensorStorage`` of 10,000 episodes x 50 steps (500k transitions, small observations), every
transition scored. Measured, one intra-op thread, median over many calls:

1. ``rb.sample(256)`` with ``RandomSampler`` (the baseline);
2. ``rb.sample(256)`` with ``CAIPrioritizedSampler``, nothing changed between samples;
3. the same with one ``rb.update_priority`` of a 50-step episode between samples (each sample
   then re-sorts the 10,000 episode totals): the ``update_priority`` time, the ``sample`` time
   and their sum;
4. after rescoring the whole buffer (``update_priority`` of all 500k transitions, as after each
   model-training call): the ``update_priority`` time and the next ``sample`` (a full sort);
5. for reference, the same with one ``rb.extend`` of a new 50-step episode (and its
   ``update_priority``) between samples: the sampler then rebuilds the episode boundaries from
   the done flags once. In the DDPG+HER loop this happens once per collected episode, i.e. once
   per 20 updates; the RandomSampler baseline gets the same extend.

Run::

    .venv/bin/python benchmarks/cai_sampler_speed.py

writes ``benchmarks/results/cai_sampler_speed.json`` (``--quick`` for a smoke run).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, RandomSampler, TensorDictReplayBuffer

import torchrl_oc  # noqa: F401  (sets up the environment as every script does)
from torchrl_oc.cai.sampler import CAIPrioritizedSampler
from torchrl_oc.utils.host import host_info

RESULTS = Path(__file__).parent / "results" / "cai_sampler_speed.json"


def episodes(num_episodes: int, steps: int, seed: int) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    n = num_episodes * steps
    done = torch.zeros(n, 1, dtype=torch.bool)
    done[steps - 1 :: steps] = True
    return TensorDict(
        {
            "observation": torch.randn(n, 4, generator=g),
            "action": torch.rand(n, 2, generator=g),
            "next": {
                "observation": torch.randn(n, 4, generator=g),
                "reward": -torch.ones(n, 1),
                "done": done,
                "cai_score": torch.rand(n, 1, generator=g),
            },
        },
        [n],
    )


def make_buffer(sampler, data: TensorDict, seed: int) -> TensorDictReplayBuffer:
    rb = TensorDictReplayBuffer(
        storage=LazyTensorStorage(len(data)),
        sampler=sampler,
        generator=torch.Generator().manual_seed(seed),
    )
    index = rb.extend(data)
    if isinstance(sampler, CAIPrioritizedSampler):
        rb.update_priority(index, data["next", "cai_score"])
    return rb


def timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def summary(times: list[float]) -> dict:
    ms = sorted(t * 1e3 for t in times)
    return {
        "median_ms": round(statistics.median(ms), 4),
        "p10_ms": round(ms[len(ms) // 10], 4),
        "p90_ms": round(ms[(9 * len(ms)) // 10], 4),
        "calls": len(ms),
    }


def load() -> dict:
    out = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    return {"uptime": out, "loadavg": list(os.getloadavg())}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=10_000)
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--calls", type=int, default=1000, help="timed calls per measurement")
    parser.add_argument("--quick", action="store_true", help="smoke run (1,000 episodes)")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    if args.quick:
        args.episodes, args.calls = 1000, 100
    torch.set_num_threads(1)
    load_before = load()

    steps, bs, calls = args.steps, args.batch_size, args.calls
    data = episodes(args.episodes, steps, seed=0)
    fresh = episodes(calls + 10, steps, seed=1)  # new episodes for the extend measurement
    g = torch.Generator().manual_seed(2)
    rbs = {
        "random": make_buffer(RandomSampler(), data, seed=0),
        "cai": make_buffer(CAIPrioritizedSampler(len(data)), data, seed=0),
    }
    results: dict = {}
    for name, rb in rbs.items():
        for _ in range(20):  # warm-up (builds the episode cache and the ranking)
            rb.sample(bs)
        results[f"{name}_sample"] = summary(
            [timed(lambda rb=rb: rb.sample(bs)) for _ in range(calls)]
        )

    # one update_priority of a random 50-step episode between samples (CAI only: RandomSampler
    # has no priorities)
    rb = rbs["cai"]
    upd, smp = [], []
    for _ in range(calls):
        ep = int(torch.randint(args.episodes, (1,), generator=g))
        index = torch.arange(ep * steps, (ep + 1) * steps)
        scores = torch.rand(steps, generator=g) * 3
        upd.append(timed(lambda index=index, scores=scores: rb.update_priority(index, scores)))
        smp.append(timed(lambda: rb.sample(bs)))
    results["cai_update_priority_50"] = summary(upd)
    results["cai_sample_after_update"] = summary(smp)
    results["cai_update_plus_sample"] = summary([a + b for a, b in zip(upd, smp)])

    # rescoring the whole buffer (once per model-training call in CAI-all): a full sort
    everything = torch.arange(len(data))
    upd, smp = [], []
    for _ in range(max(calls // 50, 5)):
        scores = torch.rand(len(data), generator=g)
        upd.append(timed(lambda scores=scores: rb.update_priority(everything, scores)))
        smp.append(timed(lambda: rb.sample(bs)))
    results["cai_update_priority_all"] = summary(upd)
    results["cai_sample_after_update_all"] = summary(smp)

    # one extend of a new 50-step episode between samples (the boundaries are rebuilt)
    for name, rb in rbs.items():
        ext, smp = [], []
        for k in range(calls):
            episode = fresh[k * steps : (k + 1) * steps]

            def write(rb=rb, episode=episode, name=name):
                index = rb.extend(episode)
                if name == "cai":
                    rb.update_priority(index, episode["next", "cai_score"])

            ext.append(timed(write))
            smp.append(timed(lambda rb=rb: rb.sample(bs)))
        results[f"{name}_extend_50"] = summary(ext)
        results[f"{name}_sample_after_extend"] = summary(smp)

    base = results["random_sample"]["median_ms"]
    ratios = {
        "cai_sample / random_sample": results["cai_sample"]["median_ms"] / base,
        "cai_update_plus_sample / random_sample": results["cai_update_plus_sample"]["median_ms"]
        / base,
        "cai_sample_after_extend / random_sample_after_extend": results["cai_sample_after_extend"][
            "median_ms"
        ]
        / results["random_sample_after_extend"]["median_ms"],
    }
    out = {
        "host": host_info(),
        "command": "python " + " ".join(sys.argv),
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor(),
            "torch": torch.__version__,
            "threads": torch.get_num_threads(),
        },
        "setup": {
            "episodes": args.episodes,
            "steps_per_episode": steps,
            "transitions": len(data),
            "storage": "LazyTensorStorage (full)",
            "batch_size": bs,
        },
        "load_before": load_before,
        "load_after": load(),
        "max_rss_mib": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "results": results,
        "ratios": {k: round(v, 3) for k, v in ratios.items()},
    }
    print(json.dumps(out, indent=1))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
