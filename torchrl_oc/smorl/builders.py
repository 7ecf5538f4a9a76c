"""The envs, pre-training data and collector of a SMORL run, built from its config.

:func:`smorl_env_kwargs` is the one place where a config becomes
:func:`~torchrl_oc.smorl.make_smorl_env` options: pre-training, training and evaluation envs
differ only in the number of objects, the horizon and what the training env adds (imagined
goals and the matching reward).
"""

from __future__ import annotations

import functools
import math

import torch
from torchrl.envs import FlattenObservation, TransformedEnv

from torchrl_oc import collectors
from torchrl_oc.envs import make_env
from torchrl_oc.envs._rearrange_scene import TABLE_CENTER
from torchrl_oc.smorl.agent import SMORLAgent
from torchrl_oc.smorl.config import (
    SMORLConfig,
    chain_subgoals,
    env_options,
    episode_steps,
    horizon,
    permanence,
)
from torchrl_oc.smorl.env import make_smorl_env
from torchrl_oc.smorl.matching_reward import MatchingReward

#: env goals drawn once per run for the flat baseline's env-goal relabelling
#: (``--flat-env-goal-ratio``)
GOAL_POOL_SIZE = 20_000

__all__ = [
    "GOAL_POOL_SIZE",
    "make_collector",
    "make_flat_env",
    "pretrain_data",
    "random_rollout",
    "smorl_env_kwargs",
    "train_env_factory",
]


def smorl_env_kwargs(cfg: SMORLConfig, max_episode_steps: int, **extra) -> dict:
    """The :func:`~torchrl_oc.smorl.make_smorl_env` options of ``cfg`` (all but the number of
    objects), with ``max_episode_steps`` and ``extra`` (e.g. the training env's goals).

    Examples:
        >>> from torchrl_oc.smorl.config import parse_config
        >>> kwargs = smorl_env_kwargs(parse_config(["--n-substeps", "50"]), 20)
        >>> kwargs["n_substeps"], kwargs["max_episode_steps"], kwargs["representation"]
        (50, 20, 'gt')
    """
    return {
        "mode": cfg.mode,
        "representation": cfg.representation,
        "encoder": cfg.encoder or None,
        "slot_presence": cfg.slot_presence,
        **permanence(cfg),
        "max_episode_steps": max_episode_steps,
        **env_options(cfg),
        **extra,
    }


def make_flat_env(
    cfg: SMORLConfig,
    n_objects: int,
    max_episode_steps: int,
    hand_start: str = "fixed",
    chain_episodes: int = 1,
):
    """MultiObjectRearrange with the per-object goals flattened to vectors (flat SAC + HER)."""
    base = make_env(
        "MultiObjectRearrange",
        n_objects=n_objects,
        mode=cfg.mode,
        action_mode="xy",
        **env_options(cfg),
        max_episode_steps=max_episode_steps,
        hand_start=hand_start,
        chain_episodes=chain_episodes,
    )
    return TransformedEnv(
        base, FlattenObservation(-2, -1, in_keys=["achieved_goal", "desired_goal"])
    )


def random_rollout(env, steps: int, seed: int):
    """``steps`` uniformly random actions (auto-reset), seeded: the pre-training data."""
    env.set_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    low, high = env.action_spec.space.low, env.action_spec.space.high

    def policy(td):
        u = torch.rand(env.action_spec.shape, generator=gen)
        return td.set("action", low + (high - low) * u)

    return env.rollout(steps, policy, break_when_any_done=False)


def pretrain_data(cfg: SMORLConfig) -> dict:
    """Random-action rollouts of ``--pretrain-steps``: the slots the goal space is fitted to
    (attention), or the states the input normalisers are fitted to (flat; with
    ``--flat-env-goal-ratio``, also ``goal_pool``: :data:`GOAL_POOL_SIZE` env goals); also the
    action spec and the env's object area (where pucks start and goals lie).

    Raises:
        ValueError: if a slot encoder finds no present slot in some frame (SMORL makes its
            goals of present slots).
    """
    seed = cfg.seed + 17
    if cfg.policy == "attention":
        env = make_smorl_env(
            cfg.n_objects, **smorl_env_kwargs(cfg, horizon(cfg), hand_start=cfg.hand_start)
        )
        td = random_rollout(env, cfg.pretrain_steps, seed)
        out = {"slots": td["next", "slots"].select("what", "where", "present")}
        if not out["slots"]["present"].any(-1).all():
            raise ValueError(
                f"The slot encoder {cfg.encoder} finds no present slot in some of the "
                f"{cfg.pretrain_steps} pre-training frames under --slot-presence "
                f"{cfg.slot_presence}: SMORL needs one in every frame to make goals of. Use an "
                "encoder trained on this env (examples/pretrain_slots.py) or --slot-presence area."
            )
    else:
        env = make_flat_env(cfg, cfg.n_objects, cfg.flat_episode_steps, cfg.hand_start)
        td = random_rollout(env, cfg.pretrain_steps, seed)
        out = {"data": td}
        if cfg.flat_env_goal_ratio > 0:  # env goals for relabelling, flattened as the env's
            out["goal_pool"] = env.base_env.sample_goals(GOAL_POOL_SIZE, seed).flatten(1)
    out["action_spec"] = env.action_spec.clone()
    half = torch.as_tensor(env.base_env.object_range, dtype=torch.float32)
    center = torch.as_tensor(TABLE_CENTER, dtype=torch.float32)
    out["object_area"] = (center - half, center + half)  # where pucks start and goals lie
    env.close()
    return out


def train_env_factory(cfg: SMORLConfig, agent: SMORLAgent):
    """A picklable constructor of the training env (multi-process collectors spawn their
    workers): one sub-goal per episode with an imagined goal and eq. (7)'s reward
    (attention), or the flat env of ``--flat-episode-steps``."""
    if cfg.policy == "flat":
        return functools.partial(
            make_flat_env,
            cfg,
            cfg.n_objects,
            cfg.flat_episode_steps,
            cfg.hand_start,
            chain_subgoals(cfg),
        )
    reward = MatchingReward(
        alpha=cfg.alpha, r_no_goal=cfg.r_no_goal, slots_key="slots", goal_key="goal"
    )
    return functools.partial(
        make_smorl_env,
        cfg.n_objects,
        **smorl_env_kwargs(
            cfg,
            horizon(cfg),
            hand_start=cfg.hand_start,
            chain_episodes=chain_subgoals(cfg),
            density=agent.density,
            goal_separation=cfg.goal_separation,
            reward=reward,
            generator=agent.goal_generator,
        ),
    )


def make_collector(cfg: SMORLConfig, agent: SMORLAgent, env_steps_done: int):
    """The ``--collector`` (:func:`torchrl_oc.collectors.make_collector`: this process, worker
    processes or Ray actors) of ``--num-workers`` envs' whole training episodes, for the env steps left after ``env_steps_done``; uniform random actions
    in the warm-up (``--warmup-policy random``)."""
    steps = episode_steps(cfg)
    per_batch = steps * cfg.num_workers
    remaining = max(cfg.steps - env_steps_done, 0)
    kwargs = dict(
        frames_per_batch=per_batch,
        total_frames=math.ceil(remaining / per_batch) * per_batch,
        init_random_frames=max(0, cfg.warmup_steps - env_steps_done)
        if cfg.warmup_policy == "random"
        else 0,
        reset_at_each_iter=True,
        auto_register_policy_transforms=False,
    )
    return collectors.make_collector(
        cfg.collector, train_env_factory(cfg, agent), agent.actor, num_workers=cfg.num_workers,
        **kwargs,
    )  # fmt: skip
