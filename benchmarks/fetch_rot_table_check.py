"""Check FetchRotTable: its top-down view, its table schedule, how well the table carries the block.

Measures, with zero actions (the arm holds still) over ``--episodes`` episodes of two table
cycles each (seeds ``--seed``, ``--seed + 1``, ...):

* how far the table's hinge angle strays from the schedule ``env.table_angle_at(t)``;
* how faithfully the table carries the block over one cycle (45 degrees in 25 steps): the
  block's turn about the table centre minus the table's turn, the change of its distance from
  the centre (radial drift) and of its height;
* the raw gym env's speed (``env.step`` with uniform random actions, one process, a reset every
  two cycles), in steps per second.

Writes to ``--out`` (default ``benchmarks/results``):

* ``fetch_rot_table_check.json``: the numbers above, the command line and the date;
* ``fetch_rot_table_view.png``: frames from ``external_camera_0`` at 256 and 64 px after 0, 10
  and 25 zero-action steps (the table and its two stripes turn, the block rides along);
* ``fetch_rot_table_schedule.png``: table angle and block angle about the table centre over one
  episode, and the measured per-step table increments against the closed-form sine profile.

Command::

    .venv/bin/python benchmarks/fetch_rot_table_check.py
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import sys
import time
from datetime import datetime

# torchrl_oc first: it sets MUJOCO_GL=egl and imports torchrl (hence triton) before any MuJoCo GL
# context exists; the other order segfaults with these torch wheels.
import torchrl_oc  # noqa: F401

# isort: split
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402

from torchrl_oc.envs.fetch import set_fetch_camera  # noqa: E402
from torchrl_oc.envs.fetch_rot_table import FetchRotTableEnv  # noqa: E402
from torchrl_oc.utils.host import host_info

_RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")
_CAMERA = "external_camera_0"


def _zero_action() -> np.ndarray:
    return np.zeros(4, dtype=np.float32)


def run_episode(env: FetchRotTableEnv, seed: int, steps: int) -> dict[str, np.ndarray]:
    """One zero-action episode: table angle, block position and block polar angle per step."""
    obs, _ = env.reset(seed=seed)
    positions, angles = [obs["achieved_goal"].copy()], [env.table_angle]
    for _ in range(steps):
        obs, *_ = env.step(_zero_action())
        positions.append(obs["achieved_goal"].copy())
        angles.append(env.table_angle)
    positions = np.array(positions)
    rel = positions[:, :2] - env.table_center
    schedule = np.array([env.table_angle_at(k * env.dt) for k in range(steps + 1)])
    return {
        "table_angle": np.array(angles),  # rad, from the hinge
        "schedule": schedule,  # rad, env.table_angle_at
        "block_polar": np.unwrap(np.arctan2(rel[:, 1], rel[:, 0])),  # rad, about the table centre
        "block_radius": np.linalg.norm(rel, axis=1),  # m
        "block_z": positions[:, 2],  # m
    }


def summarize(env: FetchRotTableEnv, episodes: list[dict[str, np.ndarray]]) -> dict:
    """Schedule error and block-carrying errors over the first table cycle of each episode."""
    cycle = env.period_steps
    rotation_deg = math.degrees(env.rotation)
    schedule_err = [np.abs(ep["table_angle"] - ep["schedule"]).max() for ep in episodes]
    rotation_err = [
        math.degrees(ep["block_polar"][cycle] - ep["block_polar"][0]) - rotation_deg
        for ep in episodes
    ]
    radial_drift = [(ep["block_radius"][cycle] - ep["block_radius"][0]) * 1e3 for ep in episodes]
    height_change = [abs(ep["block_z"][cycle] - ep["block_z"][0]) * 1e3 for ep in episodes]
    return {
        "table_schedule_max_abs_error_deg": float(np.degrees(max(schedule_err))),
        "block_rotation_per_cycle_minus_table_rotation_deg": {
            "mean": float(np.mean(rotation_err)),
            "max_abs": float(np.max(np.abs(rotation_err))),
        },
        "block_radial_drift_per_cycle_mm": {
            "mean": float(np.mean(radial_drift)),
            "max_abs": float(np.max(np.abs(radial_drift))),
        },
        "block_height_change_per_cycle_mm_max": float(np.max(height_change)),
    }


def gym_steps_per_second(env: FetchRotTableEnv, seed: int, steps: int, reset_every: int) -> float:
    """Raw ``env.step`` throughput with uniform random actions, one process."""
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    start = time.perf_counter()
    for k in range(steps):
        env.step(rng.uniform(-1.0, 1.0, 4).astype(np.float32))
        if (k + 1) % reset_every == 0:
            env.reset()
    return steps / (time.perf_counter() - start)


def plot_view(path: str, seed: int) -> None:
    """Frames at 256 and 64 px after 0, 10 and one cycle of zero-action steps."""
    frames: dict[int, list[np.ndarray]] = {}
    for size in (256, 64):
        env = FetchRotTableEnv(render_mode="rgb_array", width=size, height=size)
        set_fetch_camera(env, _CAMERA)
        shown = (0, 10, env.period_steps)
        env.reset(seed=seed)
        frames[size] = [env.render()]
        for k in range(1, shown[-1] + 1):
            env.step(_zero_action())
            if k in shown:
                frames[size].append(env.render())
        rotation_deg = math.degrees(env.rotation)
        env.close()
    fig, axes = plt.subplots(2, 3, figsize=(9, 6.4))
    for row, size in enumerate((256, 64)):
        for ax, img, step in zip(axes[row], frames[size], shown):
            ax.imshow(img)
            ax.set_title(f"{size}px, step {step}")
            ax.axis("off")
    fig.suptitle(
        f"FetchRotTable, {_CAMERA}, zero actions "
        f"(table turns {rotation_deg:g} deg per {shown[-1]} steps)"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def plot_schedule(path: str, env: FetchRotTableEnv, episode: dict[str, np.ndarray], seed: int):
    """Table and block angles over one episode; per-step increments against the sine profile."""
    moving, cycle = env.moving_steps, env.period_steps
    rotation_deg = math.degrees(env.rotation)
    angle = episode["table_angle"]
    steps = np.arange(len(angle))
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))

    axes[0].plot(steps, np.degrees(angle), label="table angle (hinge)")
    polar = episode["block_polar"] - episode["block_polar"][0]
    axes[0].plot(steps, np.degrees(polar), "--", label="block angle about the table centre")
    for start in range(0, len(angle) - 1, cycle):
        axes[0].axvline(start + moving, color="grey", lw=0.5)  # table stops
        axes[0].axvline(start + cycle, color="grey", lw=0.5)  # next cycle starts
    axes[0].set_xlabel("env step")
    axes[0].set_ylabel("degrees")
    axes[0].legend()
    axes[0].set_title(f"zero actions, seed {seed}")

    # increment of moving step k of a cycle: R sin(pi / (2M)) sin(pi (k + 1/2) / M)
    k = np.arange(moving)
    formula = rotation_deg * math.sin(math.pi / (2 * moving)) * np.sin(math.pi * (k + 0.5) / moving)
    axes[1].bar(steps[:-1], np.degrees(np.diff(angle)), label="measured per-step increment")
    label = f"{rotation_deg:g} sin(pi/{2 * moving}) sin(pi(k+1/2)/{moving})"
    for start in range(0, len(angle) - 1, cycle):
        axes[1].plot(k + start, formula, "r.", label=label if start == 0 else None)
    axes[1].set_xlabel("env step")
    axes[1].set_ylabel("degrees / step")
    axes[1].legend(fontsize=8)
    axes[1].set_title(f"sine velocity profile: {moving} moving + {cycle - moving} still steps")

    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=20, help="zero-action episodes")
    parser.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    parser.add_argument("--cycles", type=int, default=2, help="table cycles per episode")
    parser.add_argument("--view-seed", type=int, default=3, help="reset seed of the view frames")
    parser.add_argument("--speed-steps", type=int, default=1000, help="steps timed for speed")
    parser.add_argument("--out", default=_RESULTS, help="output directory")
    return parser.parse_args()


def main() -> None:
    args = parse_args()
    os.makedirs(args.out, exist_ok=True)

    env = FetchRotTableEnv()
    steps = args.cycles * env.period_steps
    seeds = range(args.seed, args.seed + args.episodes)
    episodes = [run_episode(env, s, steps) for s in tqdm(seeds, desc="episodes", unit="ep")]
    summary = {
        "host": host_info(),
        "command": shlex.join(sys.orig_argv),
        "date": datetime.now().isoformat(timespec="seconds"),
        "episodes": args.episodes,
        "seeds": [seeds[0], seeds[-1]],
        "steps_per_episode": steps,
        "dt_s": env.dt,
        "cycle": {
            "rotation_deg": math.degrees(env.rotation),
            "moving_steps": env.moving_steps,
            "still_steps": env.still_steps,
        },
        **summarize(env, episodes),
        "raw_gym_steps_per_s": round(
            gym_steps_per_second(env, args.seed, args.speed_steps, reset_every=steps)
        ),
        "speed_loop": f"env.step, uniform random actions, one process, reset every {steps} steps",
    }
    plot_schedule(
        os.path.join(args.out, "fetch_rot_table_schedule.png"), env, episodes[0], args.seed
    )
    env.close()
    plot_view(os.path.join(args.out, "fetch_rot_table_view.png"), args.view_seed)

    path = os.path.join(args.out, "fetch_rot_table_check.json")
    with open(path, "w") as f:
        json.dump(summary, f, indent=2)
        f.write("\n")
    print(json.dumps(summary, indent=2))
    print(f"wrote {path} and the two PNGs in {args.out}")


if __name__ == "__main__":
    main()
