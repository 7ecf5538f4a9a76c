"""Cost of the finite-action check on the env step (issue 6): with and without it, same run.

Usage::

    python benchmarks/action_check_overhead.py              # writes the JSON below
    python benchmarks/action_check_overhead.py --repeats 4 --envs Slide1D

Every torchrl_oc env checks each action with :func:`torchrl_oc.envs._checks.check_finite_action`
before it reaches the simulator. The baseline ("off") replaces that function by a no-op in the
env modules (the only change between the modes); a third mode ("x10") runs it 10 times per
step. The modes are timed on the same env object in short blocks, in a shuffled order each
round, so that machine noise is shared. Steps are taken as in ``benchmarks/env_throughput.py``
(random actions drawn before the clock starts, ``step_and_maybe_reset``); each step is timed,
and both the throughput (steps over the blocks' total time) and the median step time are
recorded: on a shared machine the median resists the other jobs' interruptions.

Also times the check alone on the env's action (median of many calls) and relates it to the
step time without it (``check_alone_share_of_step``), with the plain
``bool(torch.isfinite(action).all())`` for comparison. Timed alone, a torch reduction looks
cheap; inside a MuJoCo step it costs much more (its code is cold there), which is why the
check sums small actions in Python.

Writes ``benchmarks/results/action_check_overhead.json`` (with the command line). Goal: the
check costs at most 2 % of the step throughput.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import random
import statistics
import sys
import time
import timeit
from pathlib import Path

import torch
from tqdm import tqdm

import torchrl_oc  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from torchrl_oc.envs import _checks, fetch, make_env, multi_object_rearrange, slide1d
from torchrl_oc.utils.host import host_info

RESULTS = Path(__file__).parent / "results" / "action_check_overhead.json"
#: the env modules that call check_finite_action (each imported the name)
_CHECKING_MODULES = (fetch, multi_object_rearrange, slide1d)
MAX_DROP = 0.02


@contextlib.contextmanager
def patched_check(replacement):
    """Replace ``check_finite_action`` in every env module for the duration of the block."""
    saved = [module.check_finite_action for module in _CHECKING_MODULES]
    for module in _CHECKING_MODULES:
        module.check_finite_action = replacement
    try:
        yield
    finally:
        for module, original in zip(_CHECKING_MODULES, saved):
            module.check_finite_action = original


def _no_check(action, key) -> None:
    return None


def _ten_checks(action, key) -> None:
    for _ in range(10):
        _checks.check_finite_action(action, key)


MODES = {"on": _checks.check_finite_action, "off": _no_check, "x10": _ten_checks}


def time_steps(env, steps: int, warmup: int = 20) -> list[int]:
    """Nanoseconds of each of ``steps`` random-action steps (after ``warmup`` untimed ones)."""
    td = env.reset()
    actions = env.full_action_spec[env.action_key].rand((warmup + steps,))
    out = []
    for i in range(warmup + steps):
        td[env.action_key] = actions[i]
        start = time.perf_counter_ns()
        _, td = env.step_and_maybe_reset(td)
        if i >= warmup:
            out.append(time.perf_counter_ns() - start)
    return out


def checks_per_step(env, steps: int = 3) -> float:
    """How many times the env calls the check per step (must be 1: one check in one place)."""
    calls = []

    def counting(action, key):
        calls.append(key)
        _checks.check_finite_action(action, key)

    td = env.reset()
    with patched_check(counting):
        for _ in range(steps):
            td[env.action_key] = env.full_action_spec[env.action_key].rand()
            _, td = env.step_and_maybe_reset(td)
    return len(calls) / steps


def alone_cost_s(env, number: int) -> tuple[float, float]:
    """Median seconds of one check of a random action of the env, timed alone.

    Returns ``(check_finite_action, bool(torch.isfinite(action).all()))``.
    """
    action = env.full_action_spec[env.action_key].rand()
    key = env.action_key

    def median(fn) -> float:
        timer = timeit.Timer(fn)
        return statistics.median(t / number for t in timer.repeat(repeat=7, number=number))

    return (
        median(lambda: _checks.check_finite_action(action, key)),
        median(lambda: bool(torch.isfinite(action).all())),
    )


def make(name: str, args):
    if name == "Slide1D":
        return make_env(name, batch_size=[args.slide_batch])
    if name == "MultiObjectRearrange":
        return make_env(name, n_objects=3)
    return make_env(name)


def measure(name: str, args) -> dict:
    env = make(name, args)
    steps = max(args.steps // 10, 20) if name == "Slide1D" else args.steps
    per_step = checks_per_step(env)
    times: dict[str, list[list[int]]] = {mode: [] for mode in MODES}
    order = list(MODES)
    shuffle = random.Random(0).shuffle
    for _ in range(args.repeats):
        shuffle(order)
        for mode in order:
            with patched_check(MODES[mode]):
                times[mode].append(time_steps(env, steps))
    cost, plain_cost = alone_cost_s(env, number=2000 if name == "Slide1D" else 20000)
    batch = max(1, env.batch_size.numel())
    env.close()
    row = {
        "env": name,
        "batch_size": args.slide_batch if name == "Slide1D" else None,
        "checks_per_step": per_step,
        "steps_per_block": steps,
        "blocks_per_mode": args.repeats,
    }
    for mode, blocks in times.items():
        flat = [t for block in blocks for t in block]
        row[f"{mode}_steps_per_s"] = batch * len(flat) / (sum(flat) * 1e-9)
        row[f"{mode}_median_step_us"] = statistics.median(flat) * 1e-3
        row[f"{mode}_block_steps_per_s"] = [batch * len(b) / (sum(b) * 1e-9) for b in blocks]
    off_us = row["off_median_step_us"]
    row["throughput_ratio"] = row["on_steps_per_s"] / row["off_steps_per_s"]
    row["median_step_ratio"] = off_us / row["on_median_step_us"]
    row["on_added_us"] = row["on_median_step_us"] - off_us
    row["x10_added_us_per_check"] = (row["x10_median_step_us"] - off_us) / 10
    row["check_alone_us"] = cost * 1e6
    row["isfinite_all_alone_us"] = plain_cost * 1e6
    row["check_alone_share_of_step"] = cost * 1e6 / off_us
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200, help="timed steps per block")
    parser.add_argument("--repeats", type=int, default=30, help="blocks per mode")
    parser.add_argument("--slide-batch", type=int, default=65536, help="Slide1D batch size")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument(
        "--envs",
        nargs="*",
        default=["FetchPush", "FetchPickAndPlace", "MultiObjectRearrange", "Slide1D"],
    )
    parser.add_argument("--output", type=Path, default=RESULTS)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    rows = []
    for name in tqdm(args.envs, desc="envs"):
        row = measure(name, args)
        rows.append(row)
        tqdm.write(
            f"{name}: throughput with/without the check {row['throughput_ratio']:.4f}; median "
            f"step {row['on_median_step_us']:.1f} vs {row['off_median_step_us']:.1f} us "
            f"(ratio {row['median_step_ratio']:.4f}); x10: {row['x10_added_us_per_check']:.2f} "
            f"us per check; alone {row['check_alone_us']:.2f} us"
        )

    out = {
        "host": host_info(),
        "command": "python " + " ".join(sys.argv),
        "machine": {
            "platform": platform.platform(),
            "torch_threads": torch.get_num_threads(),
            # 1/5/15-min load averages at the end: this 2-core machine may be shared
            "load_average": os.getloadavg(),
        },
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
        "max_allowed_drop": MAX_DROP,
        "results": rows,
    }
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(out, indent=2))
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
