"""Tiny CAI-style and SMORL-style policies built from library components, for collector tests."""

from __future__ import annotations

import functools

import torch
from tensordict.nn import TensorDictModule
from torchrl.data import LazyTensorStorage, ReplayBuffer

from torchrl_oc.cai import CAISchedule, CAIScorer, CAITrainer, CausalActionExploration
from torchrl_oc.envs import make_env
from torchrl_oc.modules import (
    GaussianTransitionModel,
    GoalConditionedMLP,
    RunningNormalizer,
    make_slot_goal_sac_actor,
)
from torchrl_oc.objectives import TransitionModelLoss
from torchrl_oc.smorl import GoalSpaceDensity, MatchingReward, make_smorl_env

FETCH_STEPS = 50  # a Fetch episode
SMORL_STEPS = 10


class TinyCAIAgent:
    """DDPG-style actor with its normalisers, CAI-act exploration and a CAI model trainer."""

    def __init__(self, env) -> None:
        spec = env.observation_spec
        obs_dim, goal_dim = spec["observation"].shape[-1], spec["desired_goal"].shape[-1]
        act_dim = env.action_spec.shape[-1]
        self.obs_norm, self.goal_norm = RunningNormalizer(obs_dim), RunningNormalizer(goal_dim)
        net = GoalConditionedMLP(
            self.obs_norm, self.goal_norm, act_dim, tanh_output=True, num_cells=16, depth=1
        )
        self.actor = TensorDictModule(
            net, in_keys=["observation", "desired_goal"], out_keys=["action"]
        )
        self.model = GaussianTransitionModel(obs_dim, act_dim, goal_dim, num_cells=16, depth=2)
        scorer = CAIScorer(self.model, env.action_spec, num_samples=4, write_candidates=True)
        # generator=None: several workers draw from their own (seeded) global RNG
        self.policy = CausalActionExploration(self.actor, env.action_spec, scorer=scorer, eps=0.5)
        self.rb = ReplayBuffer(storage=LazyTensorStorage(10_000))
        self.cai = CAITrainer(
            TransitionModelLoss(self.model, target_scale=50.0),
            CAIScorer(self.model, env.action_spec, num_samples=4),
            self.rb,
            schedule=CAISchedule(warmup_episodes=1000, train_every=1000),  # trained by hand
            batch_size=32,
        )
        self.optimizer = torch.optim.Adam(self.actor.parameters(), lr=1e-2)

    def learn(self, batch) -> None:
        """A real learner step: normalisers, and an actor gradient step on the batch."""
        self.obs_norm.update(batch["observation"].reshape(-1, batch["observation"].shape[-1]))
        goals = batch["desired_goal"].reshape(-1, batch["desired_goal"].shape[-1])
        self.goal_norm.update(goals)
        flat = batch.reshape(-1).select("observation", "desired_goal").clone()
        loss = self.actor(flat)["action"].pow(2).mean() - self.actor(flat)["action"].mean()
        self.optimizer.zero_grad()
        loss.backward()
        self.optimizer.step()


def fetch_env_fn():
    return functools.partial(make_env, "FetchPush")


def smorl_setup():
    """A SMORL training-env constructor (ground-truth slots, imagined goals, eq. 7 reward) and
    a small goal-attention SAC actor for it."""
    env = make_smorl_env(1, max_episode_steps=SMORL_STEPS)
    env.set_seed(0)
    slots = env.rollout(40, break_when_any_done=False)["next", "slots"]
    action_spec = env.action_spec.clone()
    env.close()
    where_dim, what_dim = slots["where"].shape[-1], slots["what"].shape[-1]
    density = GoalSpaceDensity(where_dim).fit(
        slots["where"], slots["present"], what=slots["what"], generator=torch.Generator()
    )
    env_fn = functools.partial(
        make_smorl_env,
        1,
        max_episode_steps=SMORL_STEPS,
        density=density,
        reward=MatchingReward(slots_key="slots", goal_key="goal"),
    )
    actor = make_slot_goal_sac_actor(
        what_dim + where_dim, action_spec, num_heads=1, head_dim=4, num_cells=16
    )
    return env_fn, actor


def keys_and_shapes(td) -> dict:
    return {k: (tuple(v.shape), v.dtype) for k, v in td.items(True, True)}
