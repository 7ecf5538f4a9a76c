"""The sparse goal-reaching reward of the Fetch tasks, as a HER ``reward_fn``."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

__all__ = ["GoalReachedReward"]


class GoalReachedReward:
    """``r = -1`` unless the achieved goal is within ``distance_threshold`` of the goal, then 0.

    The reward of gymnasium-robotics' Fetch tasks (``compute_reward`` with ``reward_type="sparse"``),
    computed on tensordicts so that :class:`~torchrl_oc.data.her.HERReplayBuffer` can recompute it
    for relabelled goals (HER, Andrychowicz et al. 2017, https://arxiv.org/abs/1707.01495).
    Following Fetch, the reward of transition ``t`` compares the achieved goal *after* the step,
    ``("next", "achieved_goal")``, with the (relabelled) ``"desired_goal"``.

    Args:
        distance_threshold (float): success radius. Defaults to 0.05 (Fetch).

    Keyword Args:
        achieved_goal_key (NestedKey): defaults to ``("next", "achieved_goal")``.
        goal_key (NestedKey): defaults to ``"desired_goal"``.

    Returns (call):
        torch.Tensor: ``[*B, 1]`` float rewards in ``{-1, 0}``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"desired_goal": torch.zeros(2, 3),
        ...                  "next": {"achieved_goal": torch.tensor([[0.01, 0, 0], [0.2, 0, 0]])}},
        ...                 [2])
        >>> GoalReachedReward(0.05)(td)
        tensor([[ 0.],
                [-1.]])
    """

    def __init__(
        self,
        distance_threshold: float = 0.05,
        *,
        achieved_goal_key: NestedKey = ("next", "achieved_goal"),
        goal_key: NestedKey = "desired_goal",
    ) -> None:
        if isinstance(distance_threshold, bool) or not isinstance(distance_threshold, (int, float)):
            raise TypeError(
                f"distance_threshold must be a number, got {type(distance_threshold).__name__}."
            )
        if not distance_threshold > 0:
            raise ValueError(f"distance_threshold must be > 0, got {distance_threshold}.")
        self.distance_threshold = float(distance_threshold)
        self.achieved_goal_key = achieved_goal_key
        self.goal_key = goal_key

    def __call__(self, tensordict: TensorDictBase) -> torch.Tensor:
        achieved = tensordict.get(self.achieved_goal_key)
        goal = tensordict.get(self.goal_key)
        distance = torch.linalg.vector_norm(achieved - goal, dim=-1, keepdim=True)
        return (distance <= self.distance_threshold).to(achieved.dtype) - 1.0

    def __repr__(self) -> str:
        return f"{type(self).__name__}(distance_threshold={self.distance_threshold})"
