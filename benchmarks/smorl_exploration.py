"""How often SMORL's training episodes touch a puck before learning: action scale x behaviour policy.

SMORL (https://arxiv.org/abs/2011.14381) learns to push a puck only from episodes in which the
arm moved one. This counts them for the training env of ``examples/smorl.py`` (one imagined goal,
H = 20 steps per episode, random starts) under the two settings its exploration depends on
before any update:

- ``--action-scale``: metres of gripper motion per unit action (``MultiObjectRearrange``'s
  Fetch default 0.05; the SMORL release's Sawyer moves 0.1);
- the behaviour policy: uniform random actions (our warm-up) or the untrained SAC policy with
  its initial ``TanhNormal`` scale (the SMORL release warms up with its untrained policy at
  scale 0.2).

For each combination it reports the share of episodes in which some puck moved more than
``--moved-cm`` (start to end of the episode)::

    python benchmarks/smorl_exploration.py --n-objects 1 3 --episodes 100

Writes ``benchmarks/results/smorl_exploration.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch
from torchrl.envs import ExplorationType, set_exploration_type
from tqdm.auto import tqdm

from torchrl_oc.smorl import SMORLAgent, parse_config, pretrain_data, train_env_factory
from torchrl_oc.smorl.config import horizon
from torchrl_oc.utils.host import host_info

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "smorl_exploration.json"

#: (behaviour, initial policy scale); the scale is unused by the random behaviour
BEHAVIOURS = (("random", None), ("policy", 0.2), ("policy", 1.0))


def moved_share(n_objects: int, action_scale: float, behaviour: str, init_scale, args) -> float:
    argv = ["--n-objects", str(n_objects), "--action-scale", str(action_scale)]
    argv += ["--pretrain-steps", "300", "--seed", str(args.seed), "--no-progress"]
    if init_scale is not None:
        argv += ["--init-scale", str(init_scale)]
    cfg = parse_config([*argv, "--logdir", "unused"])
    torch.manual_seed(args.seed)
    agent = SMORLAgent(cfg, pretrain_data(cfg))
    env = train_env_factory(cfg, agent)()
    env.set_seed(args.seed + 5)
    steps, moved = horizon(cfg), 0
    for _ in range(args.episodes):
        with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
            td = env.rollout(steps) if behaviour == "random" else env.rollout(steps, agent.actor)
        # ground-truth slots: 0 is the arm, 1..n the pucks; xy in metres
        start = td["slots", "where"][0, 1 : n_objects + 1]
        end = td["next", "slots", "where"][-1, 1 : n_objects + 1]
        moved += int(((end - start).norm(dim=-1) > args.moved_cm / 100).any())
    env.close()
    return moved / args.episodes


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n-objects", type=int, nargs="+", default=[1, 3])
    p.add_argument("--action-scales", type=float, nargs="+", default=[0.05, 0.1])
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--moved-cm", type=float, default=1.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=OUT)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    rows = []
    combos = [
        (n, s, b, i) for n in args.n_objects for s in args.action_scales for b, i in BEHAVIOURS
    ]
    for n, scale, behaviour, init_scale in tqdm(combos, desc="settings"):
        share = moved_share(n, scale, behaviour, init_scale, args)
        rows.append(
            {
                "n_objects": n,
                "action_scale": scale,
                "behaviour": behaviour,
                "init_scale": init_scale,
                "episodes": args.episodes,
                "episodes_with_a_puck_moved": share,
            }
        )
        tqdm.write(f"{rows[-1]}")
    result = {
        "command": "python benchmarks/smorl_exploration.py " + " ".join(argv or sys.argv[1:]),
        "host": host_info(),
        "episode_steps": 20,
        "moved_cm": args.moved_cm,
        "rows": rows,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    return result


if __name__ == "__main__":
    main()
