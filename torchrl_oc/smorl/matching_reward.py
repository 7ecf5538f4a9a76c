"""SMORL's matching reward (eq. 7): match the goal object by appearance, reward its distance.

Zadaianchuk, Seitzer & Martius, "Self-supervised Visual Reinforcement Learning with
Object-centric Representations", ICLR 2021, https://arxiv.org/abs/2011.14381, eq. (7): the goal
slot ``z_g = (z_what_g, z_where_g)`` is compared with the observed slots; ``k* = argmin_k
||z_what_k - z_what_g||``; if that distance is below ``alpha``, ``r = -||z_where_k* -
z_where_g||``, otherwise ``r = r_no_goal``.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

__all__ = ["MatchingReward"]


def _join(prefix: NestedKey, name: str) -> tuple:
    prefix = (prefix,) if isinstance(prefix, str) else tuple(prefix)
    return (*prefix, name)


class MatchingReward(TensorDictModuleBase):
    """Batched eq. (7) of SMORL: distance of the matched object to the goal slot.

    Reference: SMORL, https://arxiv.org/abs/2011.14381 (alpha 1.2-1.3, r_no_goal -1.5 or -0.75
    in the reference; a sub-goal is solved when ``|r| < 0.05`` with ground-truth slots, ``< 0.2``
    with learned ones).

    Slots that are not present never match. Only the first ``goal_where.shape[-1]`` entries of
    a slot's ``where`` are compared (e.g. xy when ``where`` also holds a scale).

    Keyword Args:
        alpha (float): largest ``what`` distance that counts as a match. Defaults to 1.2 (a
            one-hot identity is ``sqrt(2)`` from any other).
        r_no_goal (float): reward when nothing matches. Defaults to -1.5.
        solved_threshold (float): ``|r|`` below which the goal counts as solved. Defaults to
            0.05 (ground truth, metres).
        slots_key (NestedKey): the slots to match (``[*B, K]`` sub-tensordict with ``what``,
            ``where``, ``present``). Defaults to ``("next", "slots")``.
        goal_key (NestedKey): the goal slot (``what``, ``where``). Defaults to ``"goal"``.
        reward_key (NestedKey): output ``[*B, 1]``. Defaults to ``("next", "reward")``.
        matched_key (NestedKey): output ``[*B, 1]`` bool. Defaults to ``("next", "goal_matched")``.
        solved_key (NestedKey): output ``[*B, 1]`` bool. Defaults to ``("next", "goal_solved")``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> reward = MatchingReward()
        >>> eye = torch.eye(3)
        >>> td = TensorDict({
        ...     "goal": {"what": eye[1], "where": torch.tensor([0.0, 0.0])},
        ...     "next": {"slots": TensorDict({
        ...         "what": eye, "where": torch.tensor([[9.0, 9.0], [0.3, 0.4], [0.0, 0.0]]),
        ...         "present": torch.ones(3, dtype=torch.bool)}, [3])}})
        >>> out = reward(td)
        >>> out["next", "reward"], out["next", "goal_matched"], out["next", "goal_solved"]
        (tensor([-0.5000]), tensor([True]), tensor([False]))
    """

    def __init__(
        self,
        *,
        alpha: float = 1.2,
        r_no_goal: float = -1.5,
        solved_threshold: float = 0.05,
        slots_key: NestedKey = ("next", "slots"),
        goal_key: NestedKey = "goal",
        reward_key: NestedKey = ("next", "reward"),
        matched_key: NestedKey = ("next", "goal_matched"),
        solved_key: NestedKey = ("next", "goal_solved"),
    ) -> None:
        super().__init__()
        for name, value in (("alpha", alpha), ("solved_threshold", solved_threshold)):
            if not (isinstance(value, (int, float)) and value > 0):
                raise ValueError(f"{name} must be a number > 0, got {value!r}.")
        self.alpha = float(alpha)
        self.r_no_goal = float(r_no_goal)
        self.solved_threshold = float(solved_threshold)
        self.slots_key, self.goal_key = slots_key, goal_key
        self.reward_key, self.matched_key, self.solved_key = reward_key, matched_key, solved_key
        self.in_keys = [
            _join(slots_key, "what"),
            _join(slots_key, "where"),
            _join(slots_key, "present"),
            _join(goal_key, "what"),
            _join(goal_key, "where"),
        ]
        self.out_keys = [reward_key, matched_key, solved_key]

    def match(
        self,
        what: torch.Tensor,
        where: torch.Tensor,
        present: torch.Tensor,
        goal_what: torch.Tensor,
        goal_where: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Match and measure, on tensors.

        Args:
            what (torch.Tensor): ``[*B, K, D_what]``.
            where (torch.Tensor): ``[*B, K, D_where+]``.
            present (torch.Tensor): ``[*B, K]`` bool.
            goal_what (torch.Tensor): ``[*B, D_what]``.
            goal_where (torch.Tensor): ``[*B, D_where]``.

        Returns:
            ``(distance, matched, index)``: the ``where`` distance of the matched slot ``[*B]``
            (``inf`` where nothing matched), the match flag ``[*B]`` bool, and ``k*`` ``[*B]``.
        """
        if what.shape[-1] != goal_what.shape[-1]:
            raise ValueError(
                f"The goal's what has size {goal_what.shape[-1]} but the slots' has "
                f"{what.shape[-1]}: the goal must be a slot of the same space."
            )
        d_where = goal_where.shape[-1]
        if where.shape[-1] < d_where:
            raise ValueError(
                f"The goal's where has size {d_where} but the slots' only {where.shape[-1]}."
            )
        what_dist = torch.linalg.vector_norm(what - goal_what.unsqueeze(-2), dim=-1)  # [*B, K]
        what_dist = what_dist.masked_fill(~present.bool(), float("inf"))
        best, index = what_dist.min(-1)
        matched = best < self.alpha
        chosen = (
            where[..., :d_where]
            .gather(-2, index[..., None, None].expand(*index.shape, 1, d_where))
            .squeeze(-2)
        )
        distance = torch.linalg.vector_norm(chosen - goal_where, dim=-1)
        distance = torch.where(matched, distance, torch.full_like(distance, float("inf")))
        return distance, matched, index

    def reward(self, distance: torch.Tensor, matched: torch.Tensor) -> torch.Tensor:
        """``-distance`` where matched, else ``r_no_goal``, as ``[*B, 1]``."""
        r = torch.where(matched, -distance, torch.full_like(distance, self.r_no_goal))
        return r.unsqueeze(-1)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        slots = tensordict.get(self.slots_key, None)
        goal = tensordict.get(self.goal_key, None)
        if slots is None or goal is None:
            raise ValueError(
                f"MatchingReward reads slots from {self.slots_key!r} and the goal from "
                f"{self.goal_key!r}; the input lacks "
                f"{self.slots_key if slots is None else self.goal_key!r}."
            )
        present = slots.get("present", None)
        if present is None:
            raise ValueError(
                f"The slots at {self.slots_key!r} have no 'present' mask; GroundTruthSlots and "
                "the slot encoder transform write it."
            )
        distance, matched, _ = self.match(
            slots.get("what"), slots.get("where"), present, goal.get("what"), goal.get("where")
        )
        tensordict.set(self.reward_key, self.reward(distance, matched))
        tensordict.set(self.matched_key, matched.unsqueeze(-1))
        tensordict.set(self.solved_key, (distance < self.solved_threshold).unsqueeze(-1))
        return tensordict
