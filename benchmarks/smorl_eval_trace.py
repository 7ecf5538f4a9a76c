"""What each sub-goal attempt of SMORL's evaluation does to its own puck and to the others.

The evaluation by composition (:class:`~torchrl_oc.smorl.SubgoalComposer`) gives each puck a
few H-step attempts in turn; its metric is the pucks' mean final distance against the passive
policy's. A policy that solves its training sub-goals can still score poorly there, either
because its attempts move the goal puck only part of the way or because later attempts push
away pucks already placed. This loads a run's checkpoint (:func:`torchrl_oc.smorl.saved_run.load_run_agent`), runs ``--episodes`` composition episodes (the run's evaluation settings, other seeds) and
records the state at reset and after every attempt (``SubgoalComposer.last_states``)::

    python benchmarks/smorl_eval_trace.py $RUNS/smorl/gt_attention_3obj/seed0

Writes ``eval_trace.json`` into the run directory (and prints it); with ``--stochastic`` the
attempts sample the policy's actions instead of taking their mean (the evaluation's
deterministic policy can rest in a state it does not leave), written to
``eval_trace_stochastic.json``; ``--eval-protocol authors`` runs the authors' protocol
(``SubgoalComposer(protocol="authors")``: the arm's start pose as one more sub-goal, every
attempt H steps) and writes ``eval_trace_authors.json``:

- per attempt (ground-truth slots, where sub-goal k is puck k): the goal puck's distance before
  and after, the share of attempts that end with it solved (< the run's ``solved_threshold``),
  that leave it where it was (moved < 5 mm: stalled), that end with the gripper at its box's
  edge (within 5 mm of the env's ``hand_range`` box), the other pucks' mean change of distance,
  and the share of attempts that push an already solved other puck out of its threshold; also
  per attempt order (first, second, ...) and per goal puck;
- per attempt, each other puck that was solved when it began: its distance, how far the
  attempt moved it and its speed when the attempt ended; summed up as ``knocked_off_pucks``
  (``drifted``: moved under 1 cm, so it sat at the threshold's edge; ``pushed_away``: ended
  beyond twice the threshold) and ``kept_pucks``;
- the 2 cm square where most attempts leave the gripper, and their share (a collapsed policy
  parks it at one point whatever the sub-goal);
- per puck and episode: the share solved at some point of the episode and at its end, and the
  share that end against the rims (within 1 cm of the env's ``rim_range``; with the default
  workspace the gripper, which stops 5 cm inside them, can no longer get behind such a puck);
- the same episodes' final / passive ratio, as in ``progress.csv``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from statistics import fmean

import torch
from torchrl.envs import ExplorationType

from torchrl_oc.smorl import SMORLEvaluator
from torchrl_oc.smorl.attempts import at_rim, attempt_stats, common_point, summarize
from torchrl_oc.smorl.config import horizon
from torchrl_oc.smorl.saved_run import load_run_agent
from torchrl_oc.utils.host import host_info
from torchrl_oc.utils.run_dir import portable_path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=123, help="offset of the episodes' seed")
    parser.add_argument(
        "--eval-protocol",
        choices=("run", "ours", "authors"),
        default="run",
        help="the composition protocol (examples/smorl.py --eval-protocol); run: the run's own; "
        "authors writes eval_trace_authors.json",
    )
    parser.add_argument(
        "--stochastic",
        action="store_true",
        help="sample the policy's actions in the attempts (SAC's exploration) instead of its "
        "mean; writes eval_trace_stochastic.json",
    )
    args = parser.parse_args()
    torch.set_num_threads(1)
    cfg, agent, state = load_run_agent(args.run_dir)
    if cfg.representation != "gt":
        sys.exit("The per-puck attribution needs ground-truth slots (sub-goal k = puck k).")
    if args.eval_protocol != "run":
        cfg = dataclasses.replace(cfg, eval_protocol=args.eval_protocol)
    evaluator = SMORLEvaluator(dataclasses.replace(cfg, eval_episodes=1), agent)
    composer = evaluator.composer
    sim = evaluator.env.base_env.sim
    exploration = ExplorationType.RANDOM if args.stochastic else ExplorationType.DETERMINISTIC
    rows, ever, final, rim, initial_d, final_d = [], [], [], [], [], []
    for episode in range(args.episodes):
        # one seeded episode (Evaluator's seeding; the global RNG draws the sampled actions)
        torch.manual_seed(cfg.seed + 10**6 + args.seed + episode)
        evaluator(args.seed + episode, exploration)
        states = composer.last_states
        rows += attempt_stats(
            composer.last_trace, states, composer.last_prev_states, cfg.solved_threshold, sim
        )
        distances = torch.stack([state["object_distance"].float() for state in states])
        ever.append((distances < cfg.solved_threshold).any(0).float().mean().item())
        final.append((distances[-1] < cfg.solved_threshold).float().mean().item())
        rim.append(at_rim(states[-1]["slots", "where"][1:], sim).float().mean().item())
        initial_d.append(distances[0].mean().item())
        final_d.append(distances[-1].mean().item())
    evaluator.close()
    by_order = {}
    for r in rows:
        by_order.setdefault(r["order"], []).append(r)
    out = {
        "command": "python benchmarks/smorl_eval_trace.py "
        + " ".join(portable_path(a, keep=3) if Path(a).is_dir() else a for a in sys.argv[1:]),
        "host": host_info(),
        "n_objects": cfg.n_objects,
        "checkpoint_env_steps": int(state["run"]["env_steps"]),
        "checkpoint_updates": int(state["run"]["updates"]),
        "episodes": args.episodes,
        "actions": "sampled" if args.stochastic else "deterministic (the mean)",
        "horizon": horizon(cfg),
        "solved_threshold": cfg.solved_threshold,
        "ratio_to_passive": fmean(final_d) / fmean(initial_d),
        "pucks_solved_at_some_point": fmean(ever),
        "pucks_solved_at_end": fmean(final),
        "pucks_at_rim_at_end": fmean(rim),
        "eval_protocol": cfg.eval_protocol,
        "attempts": summarize(rows, cfg.solved_threshold),
        "attempts_by_order": {
            str(k): summarize(v, cfg.solved_threshold) for k, v in sorted(by_order.items())
        },
        "attempts_by_goal": {
            str(k): summarize([r for r in rows if r["goal"] == k], cfg.solved_threshold)
            for k in [*range(cfg.n_objects), "arm"]
        },
        "most_common_arm_end": common_point(torch.tensor([r["arm_end"] for r in rows]))
        if rows
        else None,
    }
    print(json.dumps(out, indent=1))
    name = "eval_trace" + ("_authors" if args.eval_protocol == "authors" else "")
    name += "_stochastic.json" if args.stochastic else ".json"
    (args.run_dir / name).write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
