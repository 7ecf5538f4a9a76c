"""Per-episode imagined goals for SMORL training, as an env transform.

SMORL (Zadaianchuk, Seitzer & Martius, ICLR 2021, https://arxiv.org/abs/2011.14381): at the
start of each training episode the agent encodes its first observation, picks one present slot
uniformly, keeps its ``z_what`` and gives it a position sampled from the goal-space density.
The episode then pursues that one sub-goal, rewarded by eq. (7).
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Composite, Unbounded
from torchrl.envs import Transform

from torchrl_oc.smorl.goal_space import GoalSpaceDensity
from torchrl_oc.smorl.matching_reward import MatchingReward
from torchrl_oc.utils.tensordict import set_child

__all__ = ["SMORLGoalSampler", "sample_slot_goals"]


def sample_slot_goals(
    slots: TensorDictBase,
    density: GoalSpaceDensity,
    *,
    generator: torch.Generator | None = None,
    min_separation: float = 0.0,
    tries: int = 64,
) -> TensorDictBase:
    """One goal per batch element: a random present slot's ``what`` with a sampled ``where``.

    With ``min_separation > 0`` the goal's position (its first two ``where`` entries, xy) is
    rejection-sampled to lie at least that far from every other present slot (the goal's own
    slot excluded), as the authors' env keeps its goals >= 2.5 puck radii (0.125 m) apart:
    placing the goal object then nudges its neighbours less. Of ``tries`` candidates the first
    far enough is kept; if none is, the one farthest from the others.

    Args:
        slots (TensorDictBase): ``[*B, K]`` with ``what``, ``where``, ``present``.
        density (GoalSpaceDensity): the goal-space density.

    Keyword Args:
        generator (torch.Generator, optional): for the slot choice and the position.
        min_separation (float): metres between the goal and the other present slots (0: off).
        tries (int): candidates per goal with ``min_separation``.

    Returns:
        TensorDictBase: ``[*B]`` with ``what`` and ``where`` (size ``density.dim``).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> density = GoalSpaceDensity(2).fit(torch.rand(100, 3, 2))
        >>> slots = TensorDict({"what": torch.eye(3).expand(4, 3, 3), "where": torch.rand(4, 3, 2),
        ...                     "present": torch.tensor([[False, True, False]] * 4)}, [4, 3])
        >>> goal = sample_slot_goals(slots, density)
        >>> goal["what"].argmax(-1).tolist()  # only slot 1 is present
        [1, 1, 1, 1]
        >>> slots["present"][:] = True
        >>> goal = sample_slot_goals(slots, density, min_separation=0.3)
        >>> others = (slots["where"] - goal["where"][:, None]).norm(dim=-1)
        >>> chosen = goal["what"].argmax(-1)
        >>> bool((others[torch.arange(4), (chosen + 1) % 3] >= 0.3).all())
        True
    """
    present = slots.get("present", None)
    if present is None:
        raise ValueError("The slots have no 'present' mask; the goal must be a present slot.")
    batch = slots.batch_size[:-1]
    flat_present = present.reshape(-1, present.shape[-1]).float()
    if (flat_present.sum(-1) == 0).any():
        raise ValueError("A state without any present slot has no slot to make a goal of.")
    choice = torch.multinomial(flat_present, 1, generator=generator).squeeze(-1)
    what = slots.get("what").reshape(-1, *slots.get("what").shape[-2:])
    what = what[torch.arange(what.shape[0]), choice]
    if min_separation > 0:
        where = _separated_positions(slots, density, what, choice, min_separation, tries, generator)
    else:
        where = density.sample(what.shape[0], what=what, generator=generator).to(what.device)
    return TensorDict(
        {"what": what.reshape(*batch, -1), "where": where.reshape(*batch, -1)}, batch_size=batch
    )


def _separated_positions(slots, density, what, choice, min_separation, tries, generator):
    """``[M, dim]`` positions ``min_separation`` from the other present slots (see above)."""
    m = what.shape[0]
    candidates = density.sample(
        m * tries, what=what.repeat_interleave(tries, 0), generator=generator
    )
    candidates = candidates.to(what.device).reshape(m, tries, -1)
    where = slots.get("where").reshape(m, -1, slots.get("where").shape[-1])[..., :2]
    others = slots.get("present").reshape(m, -1).clone()
    others[torch.arange(m), choice] = False
    dist = torch.cdist(candidates[..., :2], where.to(candidates.dtype))  # [M, tries, K]
    nearest = dist.masked_fill(~others[:, None], float("inf")).min(-1).values  # [M, tries]
    ok = nearest >= min_separation
    pick = torch.where(ok.any(-1), ok.float().argmax(-1), nearest.argmax(-1))
    return candidates[torch.arange(m), pick]


class SMORLGoalSampler(Transform):
    """Env transform: a new imagined goal slot at each reset, the matching reward at each step.

    Reference: SMORL, https://arxiv.org/abs/2011.14381 (sec. 3.3). At reset it writes
    ``goal_key`` (``what``, ``where``) from :func:`sample_slot_goals` on the reset slots; at each
    step it carries the goal into ``"next"`` and, with a ``reward``, replaces the env's reward
    by :class:`MatchingReward` of the next slots (the task reward of the episode's sub-goal).
    Put it after the slot transform (:class:`~torchrl_oc.transforms.GroundTruthSlots` or the
    slot encoder).

    Args:
        density (GoalSpaceDensity): the fitted goal-space density.

    Keyword Args:
        reward (MatchingReward, optional): computes the step reward. Defaults to none (the
            env's reward is kept).
        slots_key (NestedKey): defaults to ``"slots"``.
        goal_key (NestedKey): defaults to ``"goal"``.
        reward_key (NestedKey): the env's reward key. Defaults to ``"reward"``.
        generator (torch.Generator, optional): seeds the goals (``None``: torch's global RNG,
            e.g. in collector worker processes, which cannot receive a generator).
        min_separation (float): metres between an imagined goal and the other present slots
            at reset (:func:`sample_slot_goals`); 0 (default): off.

    Examples:
        >>> import torch
        >>> from torchrl.envs import Compose, TransformedEnv
        >>> from torchrl_oc.envs import make_env
        >>> from torchrl_oc.transforms import GroundTruthSlots
        >>> density = GoalSpaceDensity(2).fit(torch.rand(100, 3, 2) * 0.3 + 1.0)
        >>> env = TransformedEnv(make_env("MultiObjectRearrange", n_objects=2, max_episode_steps=4),
        ...                      Compose(GroundTruthSlots(), SMORLGoalSampler(density,
        ...                              reward=MatchingReward(slots_key="slots"))))
        >>> td = env.rollout(4)
        >>> td["goal", "where"].shape, bool((td["goal", "where"] == td["goal", "where"][0]).all())
        (torch.Size([4, 2]), True)
        >>> bool((td["next", "reward"] <= 0).all())
        True
        >>> env.close()
    """

    def __init__(
        self,
        density: GoalSpaceDensity,
        *,
        reward: MatchingReward | None = None,
        slots_key: NestedKey = "slots",
        goal_key: NestedKey = "goal",
        reward_key: NestedKey = "reward",
        generator: torch.Generator | None = None,
        min_separation: float = 0.0,
    ) -> None:
        super().__init__(in_keys=[slots_key], out_keys=[goal_key])
        if not min_separation >= 0:
            raise ValueError(f"min_separation must be >= 0 (metres), got {min_separation!r}.")
        self.min_separation = float(min_separation)
        self.density = density
        self.reward = reward
        self.slots_key, self.goal_key, self.reward_key = slots_key, goal_key, reward_key
        self.generator = generator

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        slots = tensordict_reset.get(self.slots_key, None)
        if slots is None:
            raise ValueError(
                f"SMORLGoalSampler needs {self.slots_key!r} at reset: put it after the slot "
                "transform (GroundTruthSlots or the slot encoder) in the Compose."
            )
        goal = sample_slot_goals(
            slots, self.density, generator=self.generator, min_separation=self.min_separation
        )
        set_child(tensordict_reset, self.goal_key, goal)
        return tensordict_reset

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        goal = tensordict.get(self.goal_key)
        set_child(next_tensordict, self.goal_key, goal.clone())
        if self.reward is not None:
            slots = next_tensordict.get(self.slots_key)
            distance, matched, _ = self.reward.match(
                slots.get("what"),
                slots.get("where"),
                slots.get("present"),
                goal.get("what"),
                goal.get("where"),
            )
            next_tensordict.set(self.reward_key, self.reward.reward(distance, matched))
        return next_tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        slots = observation_spec[self.slots_key]
        batch = observation_spec.shape
        observation_spec[self.goal_key] = Composite(
            what=Unbounded((*batch, slots["what"].shape[-1]), dtype=torch.float32),
            where=Unbounded((*batch, self.density.dim), dtype=torch.float32),
            shape=batch,
            device=observation_spec.device,
        )
        return observation_spec
