"""The evaluation of a SMORL run: test episodes by sub-goal composition or with the full goal."""

from __future__ import annotations

import functools

import torch
from torchrl.envs import ExplorationType, set_exploration_type

from torchrl_oc.smorl.agent import SMORLAgent
from torchrl_oc.smorl.builders import make_flat_env, smorl_env_kwargs
from torchrl_oc.smorl.composer import SubgoalComposer, arm_subgoal
from torchrl_oc.smorl.config import SMORLConfig, eval_steps, horizon
from torchrl_oc.smorl.env import make_smorl_env

__all__ = ["SMORLEvaluator"]


class SMORLEvaluator:
    """The test episodes of a run: by composition (attention) or with the full goal (flat).

    Reference: SMORL, https://arxiv.org/abs/2011.14381 (evaluation by composition,
    :class:`~torchrl_oc.smorl.SubgoalComposer` with ``--eval-protocol``). Each call seeds
    its episodes from the env steps, so a resumed run evaluates the same episodes; it returns
    the average final object distance, the passive policy's (the distance at reset) and the
    success rate over ``--eval-episodes`` episodes on ``--eval-n-objects`` pucks.

    Args:
        cfg (SMORLConfig): the run's settings.
        agent (SMORLAgent): whose actor acts (deterministically unless told otherwise).
    """

    def __init__(self, cfg: SMORLConfig, agent: SMORLAgent) -> None:
        self.cfg, self.agent = cfg, agent
        n = cfg.eval_n_objects or cfg.n_objects
        self.max_steps = eval_steps(cfg, n)
        self.generator = torch.Generator()
        if cfg.policy == "attention":
            self.env = make_smorl_env(n, **smorl_env_kwargs(cfg, self.max_steps))
            slots = self.env.transform[0]
            if cfg.representation == "gt":
                goal_slots_fn = slots.goal_slots
            else:  # the goal image through the encoder
                goal_slots_fn = functools.partial(_encode_goal_image, slots)
            self.composer = SubgoalComposer(
                self.env,
                agent.actor,
                goal_slots_fn,
                reward=agent.reward,
                horizon=horizon(cfg),
                stop_when_solved=cfg.eval_stop_when_solved if cfg.eval_protocol == "ours" else None,
                max_steps=self.max_steps,
                protocol=cfg.eval_protocol,
                # the hand's start pose: the arm's slot at reset (ground truth: slot 0); a
                # learned slot set does not say which slot is the arm
                start_subgoals_fn=arm_subgoal
                if cfg.eval_protocol == "authors" and cfg.representation == "gt"
                else None,
                generator=self.generator,
            )
        else:
            self.env = make_flat_env(cfg, n, self.max_steps)

    def __call__(
        self, env_steps: int, exploration_type: ExplorationType = ExplorationType.DETERMINISTIC
    ) -> dict[str, float]:
        seed = self.cfg.seed + 10**6 + env_steps  # the same episodes after a resume
        self.env.set_seed(seed)
        self.generator.manual_seed(seed)
        if self.cfg.policy == "attention":
            return self.composer.evaluate(self.cfg.eval_episodes, exploration_type)
        final, initial, success = [], [], []
        with torch.no_grad(), set_exploration_type(exploration_type):
            for _ in range(self.cfg.eval_episodes):
                td = self.env.rollout(self.max_steps, self.agent.actor)
                initial.append(td["object_distance"][0].mean())
                final.append(td["next", "object_distance"][-1].mean())
                success.append(td["next", "is_success"][-1].float().all().float())
        return {
            "avg_final_distance": float(torch.stack(final).mean()),
            "passive_distance": float(torch.stack(initial).mean()),
            "success_rate": float(torch.stack(success).mean()),
        }

    def close(self) -> None:
        """Close the evaluation env."""
        self.env.close()


def _encode_goal_image(slot_transform, td):
    """The goal image's slots: the slot encoder on ``"goal_pixels"`` (visual SMORL)."""
    goal = td.select("goal_pixels").rename_key_("goal_pixels", "pixels")
    return slot_transform(goal).get("slots")
