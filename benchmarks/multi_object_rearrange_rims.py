"""How often MultiObjectRearrange's arm squeezes a puck through a rim, with and without the fix.

The rims stop pucks only and the mocap-driven gripper pushes with any force, so a puck caught
between the gripper and a rim could be pressed through it and slide off the table (found in
the replay buffer of a SMORL run with ``--workspace inset``: 1.5 % of its transitions had a
puck beyond the rims). Since then each step sets such a puck back against the rim
(``RearrangeSim.keep_pucks_inside_rims``). This drives the gripper with saturated random
actions (each coordinate -1 or +1, the actions of a collapsed SAC policy), in 20-step episodes
with SMORL's action scale 0.1, for each ``examples/smorl.py --workspace``, with the fix off and
on, and counts:

- ``escaped_steps``: steps that end with a puck's centre more than 1 cm beyond a rim's face
  (the puck is through the rim, not just pressed into it);
- ``worst_beyond_rim_m``: the farthest a puck's centre got beyond a rim's face (0: never);
- ``corrections``: pucks set back by the fix::

    .venv/bin/python benchmarks/multi_object_rearrange_rims.py

Writes ``benchmarks/results/multi_object_rearrange_rims.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

from torchrl_oc.envs._rearrange_scene import TABLE_CENTER
from torchrl_oc.envs.multi_object_rearrange import MultiObjectRearrangeEnv
from torchrl_oc.smorl.config import WORKSPACES
from torchrl_oc.utils.host import host_info

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "multi_object_rearrange_rims.json"
# WORKSPACES: examples/smorl.py's --workspace choices (MultiObjectRearrange's hand_range /
# rim_range), from torchrl_oc.smorl.config


def count(workspace: dict, fix: bool, steps: int, n_objects: int, seed: int) -> dict:
    env = MultiObjectRearrangeEnv(
        n_objects, action_mode="xy", action_scale=0.1, max_episode_steps=20, **workspace
    )
    env.sim.keep_pucks_inside_rims = fix
    env.set_seed(seed)
    rng = np.random.default_rng(seed)
    rim = np.asarray(env.sim.rim_range)
    td = env.reset()
    escaped, worst = 0, 0.0
    for _ in range(steps):
        action = torch.as_tensor(rng.choice([-1.0, 1.0], size=2), dtype=torch.float32)
        _, td = env.step_and_maybe_reset(td.set("action", action))
        beyond = (np.abs(env.sim.object_xy() - TABLE_CENTER) - rim).max()
        worst = max(worst, float(beyond))
        escaped += int(beyond > 0.01)
    out = {
        "fix": fix,
        "steps": steps,
        "escaped_steps": escaped,
        "escaped_share": escaped / steps,
        "worst_beyond_rim_m": round(worst, 4),
        "corrections": env.sim.rim_corrections,
    }
    env.close()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=10_000)
    parser.add_argument("--n-objects", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--output", type=Path, default=OUT)
    args = parser.parse_args()
    torch.set_num_threads(1)
    results = {}
    for name, workspace in WORKSPACES.items():
        results[name] = [
            count(workspace, fix, args.steps, args.n_objects, args.seed) for fix in (False, True)
        ]
        print(name, json.dumps(results[name]), flush=True)
    out = {
        "command": "python benchmarks/multi_object_rearrange_rims.py " + " ".join(sys.argv[1:]),
        "host": host_info(),
        "n_objects": args.n_objects,
        "action_scale": 0.1,
        "episode_steps": 20,
        "actions": "saturated random: each coordinate -1 or +1",
        "workspaces": {
            k: {kk: None if v is None else list(v) for kk, v in w.items()}
            for k, w in WORKSPACES.items()
        },
        "results": results,
    }
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
