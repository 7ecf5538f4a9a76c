"""Steps per second of every torchrl_oc env, next to the raw gymnasium env in the same run.

Usage::

    python benchmarks/env_throughput.py                 # all envs, writes the JSON below
    python benchmarks/env_throughput.py --steps 500 --envs FetchPush Slide1D
    python benchmarks/env_throughput.py --threads 1     # on a machine shared with other jobs

Writes ``benchmarks/results/env_throughput.json``: for each env and mode (state / pixels), the
TorchRL env's steps/s, the raw gymnasium env's steps/s where there is one, and their ratio.
Goals (issue #2): TorchRL >= 70 % of raw gymnasium; MultiObjectRearrange with 64x64 pixels
>= 100 frames/s in one process; Slide1D >= 1e6 steps/s batched.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import gymnasium as gym
import torch
from tqdm import tqdm

import torchrl_oc  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from torchrl_oc.envs import make_env
from torchrl_oc.envs.fetch import FETCH_TASKS, set_fetch_camera
from torchrl_oc.utils.host import host_info

RESULTS = Path(__file__).parent / "results" / "env_throughput.json"


def time_torchrl(env, steps: int, warmup: int = 20) -> float:
    """Steps/s of ``env`` under random actions, resetting finished sub-envs.

    Actions are drawn before the clock starts (as for the raw env), so only the env is timed.
    """
    td = env.reset()
    actions = env.full_action_spec[env.action_key].rand((warmup + steps,))
    for i in range(warmup):
        td[env.action_key] = actions[i]
        _, td = env.step_and_maybe_reset(td)
    start = time.perf_counter()
    for i in range(warmup, warmup + steps):
        td[env.action_key] = actions[i]
        _, td = env.step_and_maybe_reset(td)
    elapsed = time.perf_counter() - start
    return steps * max(1, env.batch_size.numel()) / elapsed


def time_gym(gym_env, steps: int, render: bool, warmup: int = 20) -> float:
    """Steps/s of a raw gymnasium env under random actions (rendering each step if asked)."""
    gym_env.reset(seed=0)
    actions = [gym_env.action_space.sample() for _ in range(warmup + steps)]
    start = None
    for i in range(warmup + steps):
        if i == warmup:
            start = time.perf_counter()
        _, _, terminated, truncated, _ = gym_env.step(actions[i])
        if render:
            gym_env.render()
        if terminated or truncated:
            gym_env.reset()
    return steps / (time.perf_counter() - start)


def raw_fetch(name: str, pixels: bool, image_size: int):
    kwargs = {"max_episode_steps": 50}
    if pixels:
        kwargs.update(render_mode="rgb_array", width=image_size, height=image_size)
    env = gym.make(FETCH_TASKS[name], **kwargs)
    if pixels:
        set_fetch_camera(env, "external_camera_0")
    return env


def raw_rot_table(pixels: bool, image_size: int):
    from torchrl_oc.envs.fetch_rot_table import FetchRotTableEnv

    kwargs = {"render_mode": "rgb_array", "width": image_size, "height": image_size}
    env = gym.wrappers.TimeLimit(FetchRotTableEnv(**(kwargs if pixels else {})), 50)
    if pixels:
        set_fetch_camera(env, "external_camera_0")
    return env


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1000, help="timed steps per measurement")
    parser.add_argument("--image-size", type=int, default=64)
    parser.add_argument("--slide-batch", type=int, default=65536, help="Slide1D batch size")
    parser.add_argument("--envs", nargs="*", default=None, help="subset of env names")
    parser.add_argument("--threads", type=int, default=2, help="torch intra-op threads")
    parser.add_argument("--output", type=Path, default=RESULTS)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    names = args.envs or [*FETCH_TASKS, "FetchRotTable", "MultiObjectRearrange", "Slide1D"]
    rows = []
    for name in tqdm(names, desc="envs"):
        modes = [False] if name == "Slide1D" else [False, True]
        for pixels in modes:
            row = {"env": name, "pixels": pixels}
            if name == "Slide1D":
                env = make_env(name, batch_size=[args.slide_batch])
                row["batch_size"] = args.slide_batch
                row["torchrl_steps_per_s"] = time_torchrl(env, max(args.steps // 10, 20))
            elif name == "MultiObjectRearrange":
                kw = {"from_pixels": pixels, "image_size": args.image_size} if pixels else {}
                env = make_env(name, n_objects=3, **kw)
                row["torchrl_steps_per_s"] = time_torchrl(env, args.steps)
            else:
                kw = {"from_pixels": True, "image_size": args.image_size} if pixels else {}
                env = make_env(name, **kw)
                raw = (
                    raw_fetch(name, pixels, args.image_size)
                    if name in FETCH_TASKS
                    else (raw_rot_table(pixels, args.image_size))
                )
                # alternate to share any machine noise between the two
                tr, gy = [], []
                for _ in range(2):
                    gy.append(time_gym(raw, args.steps // 2, render=pixels))
                    tr.append(time_torchrl(env, args.steps // 2))
                raw.close()
                row["torchrl_steps_per_s"] = sum(tr) / len(tr)
                row["gym_steps_per_s"] = sum(gy) / len(gy)
                row["ratio"] = row["torchrl_steps_per_s"] / row["gym_steps_per_s"]
            env.close()
            rows.append(row)
            tqdm.write(json.dumps(row))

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
        "image_size": args.image_size,
        "results": rows,
    }
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(out, indent=2))
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
