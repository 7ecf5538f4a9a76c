"""Evaluate checkpoints of examples/cai_ddpg_her.py on more test episodes than the run used.

A run evaluates 50 deterministic test episodes per point (the paper: 100), so two variants at
0.04 and 0.14 success (2 and 7 of 50) are not told apart with confidence. This loads each run's
last checkpoint (its networks and normalisers; the buffer is not needed), runs ``--episodes``
deterministic test episodes on the same seeded envs for every run, and reports the success
rate, the object moved / lifted rates and a 95 % Wilson interval of the success rate::

    python benchmarks/cai_rl_eval.py $RUNS/cai_rl_v7/FetchPickAndPlace/her/seed0 \\
        $RUNS/cai_rl_v7/FetchPickAndPlace/bonus-cheap-m0.25-first8/seed0 \\
        --episodes 200 --output benchmarks/results/cai_rl/FetchPickAndPlace/eval_200.json

The episodes are seeded with ``--seed`` (default 12345, away from the runs' own evaluation
seeds ``seed + 10**6 + episodes``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from functools import partial
from pathlib import Path

import torch

from torchrl_oc.cai import ddpg_her as example
from torchrl_oc.envs import make_env
from torchrl_oc.utils import evaluate_goal_policy
from torchrl_oc.utils.host import host_info
from torchrl_oc.utils.run_dir import portable_path, saved_config_argv

ROOT = Path(__file__).resolve().parents[1]
portable = partial(portable_path, root=ROOT, keep=4)


def wilson(successes: float, n: int, z: float = 1.96) -> list[float]:
    """The 95 % Wilson score interval of a binomial rate.

    Examples:
        >>> wilson(7, 50)
        [0.0695, 0.2619]
    """
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return [round(centre - half, 4), round(centre + half, 4)]


def evaluate(run_dir: Path, episodes: int, seed: int) -> dict:
    saved = json.loads((run_dir / "config.json").read_text())
    cfg = example.parse_config(saved_config_argv(example.Config, saved))
    state = torch.load(run_dir / "checkpoint" / "state.pt", weights_only=False)
    env = make_env(cfg.env)
    agent = example.Agent(cfg, env)
    agent.loss.load_state_dict(state["agent"]["loss"])
    agent.obs_norm.load_state_dict(state["agent"]["obs_norm"])
    agent.goal_norm.load_state_dict(state["agent"]["goal_norm"])
    env.set_seed(seed)
    stats = evaluate_goal_policy(env, agent.actor, episodes, max_steps=cfg.max_episode_steps)
    env.close()
    n = int(stats["eval_episodes"])
    return {
        "run": portable(run_dir),
        "env": cfg.env,
        "variant": cfg.variant,
        "seed": cfg.seed,
        "checkpoint_episodes": int(state["run"]["episodes"]),
        "eval_episodes": n,
        "success_rate": stats["success_rate"],
        "success_95ci": wilson(stats["success_rate"] * n, n),
        "object_moved": stats["object_moved"],
        "object_lifted": stats["object_lifted"],
        "in_run_success_rate": float(state["run"]["rows"][-1]["success_rate"]),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dirs", type=Path, nargs="+")
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--seed", type=int, default=12345)
    parser.add_argument("--output", type=Path, required=True)
    args = parser.parse_args()
    torch.set_num_threads(1)
    missing = [d for d in args.run_dirs if not (d / "checkpoint" / "state.pt").exists()]
    if missing:
        sys.exit(f"No checkpoint in {', '.join(map(str, missing))} (run_dir/checkpoint/state.pt).")
    rows = []
    for run_dir in args.run_dirs:
        rows.append(evaluate(run_dir, args.episodes, args.seed))
        print(json.dumps(rows[-1]), flush=True)
    out = {
        "command": "python benchmarks/cai_rl_eval.py "
        + " ".join(portable(a) if Path(a).is_dir() else a for a in sys.argv[1:]),
        "host": host_info(),
        "episodes": args.episodes,
        "seed": args.seed,
        "runs": rows,
    }
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
