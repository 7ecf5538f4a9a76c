"""Throughput of the batched Slide1D env (steps per second), and its random-policy statistics.

Measures two loops on one process: ``env.rand_step`` (no resets) and the auto-resetting
``env.step_and_maybe_reset`` with uniform random actions, at several batch sizes; and, under
the uniform random policy, the fraction of steps with control (``("next", "control")``),
contact and success, which the CAI benchmarks rely on.

Command (writes ``benchmarks/results/slide1d_throughput.json``)::

    .venv/bin/python benchmarks/slide1d_throughput.py
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import torch

from torchrl_oc.envs.slide1d import Slide1DEnv
from torchrl_oc.utils.host import host_info


def _time_loop(env: Slide1DEnv, n_steps: int, auto_reset: bool) -> float:
    td = env.reset()
    action_shape = (*env.batch_size, 1)
    # warm-up
    for _ in range(5):
        td["action"] = torch.rand(action_shape) * 2 - 1
        _, td = env.step_and_maybe_reset(td)
    start = time.perf_counter()
    for _ in range(n_steps):
        if auto_reset:
            td["action"] = torch.rand(action_shape) * 2 - 1
            _, td = env.step_and_maybe_reset(td)
        else:
            td = env.rand_step(td)
    elapsed = time.perf_counter() - start
    return n_steps * env.batch_size.numel() / elapsed


def _random_policy_stats(batch: int, seed: int) -> dict:
    torch.manual_seed(seed)
    env = Slide1DEnv(batch_size=(batch,), seed=seed)
    data = env.rollout(env.max_episode_steps, break_when_any_done=False)
    nxt = data["next"]
    return {
        "episodes": batch,
        "control_fraction": nxt["control"].float().mean().item(),
        "contact_fraction": nxt["contact"].float().mean().item(),
        "episodes_with_control": nxt["control"].any(-2).float().mean().item(),
        "success_fraction": nxt["is_success"].float().mean().item(),
        "final_step_success": nxt["is_success"][:, -1].float().mean().item(),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 1024, 65536])
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument(
        "--out",
        default=os.path.join(os.path.dirname(__file__), "results", "slide1d_throughput.json"),
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    results = []
    for batch in args.batch_sizes:
        env = Slide1DEnv(batch_size=(batch,), seed=0)
        n_steps = args.steps if batch > 1 else 10 * args.steps
        for auto_reset in (False, True):
            sps = _time_loop(env, n_steps, auto_reset)
            results.append(
                {
                    "batch_size": batch,
                    "loop": "step_and_maybe_reset" if auto_reset else "rand_step",
                    "steps": n_steps,
                    "env_steps_per_s": sps,
                }
            )
    record = {
        "host": host_info(),
        "command": "python benchmarks/slide1d_throughput.py "
        + " ".join(
            [f"--batch-sizes {' '.join(map(str, args.batch_sizes))}", f"--steps {args.steps}"]
            + [f"--threads {args.threads}"]
        ),
        "torch": torch.__version__,
        "machine": platform.processor() or platform.machine(),
        "torch_threads": torch.get_num_threads(),
        "cpu_count": os.cpu_count(),
        "load_average_1min_at_end": None,
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
        "throughput": results,
        "random_policy": _random_policy_stats(batch=65536, seed=0),
    }
    record["load_average_1min_at_end"] = os.getloadavg()[0]  # the machine is shared
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(record, f, indent=2)
    print(json.dumps(record, indent=2))


if __name__ == "__main__":
    main()
