"""SMORL's evaluation by composition: attempt the goal's sub-goals one at a time.

SMORL (Zadaianchuk, Seitzer & Martius, ICLR 2021, https://arxiv.org/abs/2011.14381, sec. 3.4):
the goal observation (goal image through the encoder, or the ground-truth goal state) is split
into sub-goals, one slot each; the policy attempts them one at a time (random start, then
cyclic), H steps each, skipping those already solved; the episode lasts ``(2 (N + 1) - 1) H``
steps. The metric is the average final distance of the objects to their goal positions, against
the passive policy (no movement), and success (every object within 0.05).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.envs import EnvBase, ExplorationType, set_exploration_type

from torchrl_oc.smorl.matching_reward import MatchingReward

__all__ = ["SubgoalComposer"]


class SubgoalComposer:
    """Run a goal-slot policy on a multi-object goal by attempting one sub-goal at a time.

    Reference: SMORL, https://arxiv.org/abs/2011.14381 (evaluation by composition).

    Each episode: reset the env, turn it into sub-goals with ``goal_slots_fn`` (a ``[M]``
    tensordict of goal slots with ``what``, ``where``, ``present``; e.g.
    :meth:`~torchrl_oc.transforms.GroundTruthSlots.goal_slots`, or the slot encoder applied to
    ``"goal_pixels"``), pick a random present sub-goal and go cyclically. At each visit the
    sub-goal is checked with ``reward`` (solved: matched and within ``solved_threshold``); a
    solved one is skipped, otherwise the policy pursues it (written to ``goal_key``) for up to
    ``horizon`` steps, stopping early once it is solved (``stop_when_solved=True``, the
    default), or for exactly ``horizon`` steps (``stop_when_solved=False``, as the authors' code,
    martius-lab/SMORL ``rlkit/envs/gt_wrapper.py``, switches sub-goals only every H steps). The
    episode ends after ``max_steps`` env steps or once every sub-goal is solved at a visit.

    The env must be unbatched and write ``slots_key`` (and, for the metrics, the objects'
    ``distance_key`` to their goals and ``success_key``, as MultiObjectRearrange does).

    Args:
        env (EnvBase): the evaluation env (with the slot transform).
        policy (TensorDictModuleBase): the goal-slot policy, run deterministically.
        goal_slots_fn (Callable[[TensorDictBase], TensorDictBase]): reset tensordict -> sub-goals.

    Keyword Args:
        reward (MatchingReward): decides "solved"; its keys are not used (it is called on the
            slots of ``slots_key``). Defaults to ``MatchingReward()``.
        horizon (int): H, steps per attempt. Defaults to 20 (rearrange; 15 for push).
        stop_when_solved (bool): end an attempt as soon as its sub-goal is solved (default
            ``True``), or always give it ``horizon`` steps (``False``).
        max_steps (int, optional): steps per episode; defaults to ``env.max_episode_steps``.
        slots_key, goal_key (NestedKey): defaults ``"slots"``, ``"goal"``.
        distance_key (NestedKey): per-object goal distance. Defaults to ``"object_distance"``.
        success_key (NestedKey): defaults to ``"is_success"``.
        generator (torch.Generator, optional): for the random first sub-goal.

    Examples:
        >>> import torch
        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl_oc.envs import make_env
        >>> from torchrl_oc.transforms import GroundTruthSlots
        >>> gt = GroundTruthSlots()
        >>> env = TransformedEnv(make_env("MultiObjectRearrange", n_objects=2), gt)
        >>> passive = lambda td: td.set("action", torch.zeros(2))
        >>> composer = SubgoalComposer(env, passive, gt.goal_slots, horizon=20)
        >>> stats = composer.evaluate(2)
        >>> stats["avg_final_distance"] == stats["passive_distance"], stats["success_rate"]
        (True, 0.0)
        >>> [steps for _, steps, _ in composer.last_trace]  # (2 (2 + 1) - 1) x 20 steps
        [20, 20, 20, 20, 20]
        >>> len(composer.last_states), composer.last_states[-1]["object_distance"].shape
        (6, torch.Size([2]))
        >>> env.close()
    """

    def __init__(
        self,
        env: EnvBase,
        policy: TensorDictModuleBase | Callable,
        goal_slots_fn: Callable[[TensorDictBase], TensorDictBase],
        *,
        reward: MatchingReward | None = None,
        horizon: int = 20,
        stop_when_solved: bool = True,
        max_steps: int | None = None,
        slots_key: NestedKey = "slots",
        goal_key: NestedKey = "goal",
        distance_key: NestedKey = "object_distance",
        success_key: NestedKey = "is_success",
        generator: torch.Generator | None = None,
    ) -> None:
        if env.batch_size != torch.Size([]):
            raise ValueError(
                f"SubgoalComposer runs one unbatched env, got batch size {tuple(env.batch_size)}."
            )
        if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1:
            raise ValueError(f"horizon must be a positive int, got {horizon!r}.")
        if max_steps is None:
            max_steps = getattr(env, "max_episode_steps", None)
            if max_steps is None:
                raise ValueError("Pass max_steps: the env has no max_episode_steps.")
        self.env, self.policy, self.goal_slots_fn = env, policy, goal_slots_fn
        self.reward = reward if reward is not None else MatchingReward()
        self.horizon, self.max_steps = horizon, int(max_steps)
        self.stop_when_solved = bool(stop_when_solved)
        self.slots_key, self.goal_key = slots_key, goal_key
        self.distance_key, self.success_key = distance_key, success_key
        self.generator = generator
        #: the attempts of the last episode: (sub-goal index, steps taken, solved at the visit)
        self.last_trace: list[tuple[int, int, bool]] = []
        #: the env's tensordict at reset and after each attempt of ``last_trace``
        #: (``len(last_trace) + 1`` of them): what an attempt did to its own and the other
        #: objects, and where it left the arm
        self.last_states: list[TensorDictBase] = []

    def _solved(self, td: TensorDictBase, goals: TensorDictBase) -> torch.Tensor:
        """``[M]`` bool: which sub-goals the slots of ``td`` solve now."""
        slots = td.get(self.slots_key)
        m = goals.shape[0]
        distance, matched, _ = self.reward.match(
            slots.get("what").expand(m, *slots.get("what").shape),
            slots.get("where").expand(m, *slots.get("where").shape),
            slots.get("present").expand(m, *slots.get("present").shape),
            goals.get("what"),
            goals.get("where"),
        )
        return matched & (distance < self.reward.solved_threshold)

    @torch.no_grad()
    def run_episode(self) -> dict[str, float]:
        """One episode; returns ``initial_distance``, ``final_distance``, ``success``, ``steps``."""
        td = self.env.reset()
        states = [td.clone()]
        initial = td.get(self.distance_key).float().mean()
        goals = self.goal_slots_fn(td)
        present = goals.get("present", None)
        if present is not None:
            goals = goals[present.bool()]
        m = goals.shape[0]
        trace: list[tuple[int, int, bool]] = []
        steps = 0
        current = int(torch.randint(m, (1,), generator=self.generator)) if m else 0
        while m and steps < self.max_steps:
            solved = self._solved(td, goals)
            if bool(solved.all()):
                break
            if bool(solved[current]):
                trace.append((current, 0, True))
                states.append(states[-1])
                current = (current + 1) % m
                continue
            goal = goals[current].select("what", "where")
            taken = 0
            while taken < self.horizon and steps < self.max_steps:
                td.set(self.goal_key, goal.clone())
                td = self.policy(td)
                td = self.env.step(td).get("next")
                taken += 1
                steps += 1
                if self.stop_when_solved and bool(
                    self._solved(td, goals[current : current + 1])[0]
                ):
                    break
            trace.append((current, taken, False))
            states.append(td.clone())
            current = (current + 1) % m
        self.last_trace, self.last_states = trace, states
        return {
            "initial_distance": float(initial),
            "final_distance": float(td.get(self.distance_key).float().mean()),
            "success": float(td.get(self.success_key).float().all()),
            "steps": steps,
        }

    def evaluate(
        self,
        num_episodes: int,
        exploration_type: ExplorationType = ExplorationType.DETERMINISTIC,
    ) -> dict[str, float]:
        """Run ``num_episodes`` episodes and average; the policy acts deterministically unless
        ``exploration_type`` says otherwise (e.g. ``ExplorationType.RANDOM``: sampled actions).

        Returns:
            dict: ``avg_final_distance`` (mean object-goal distance at the end),
            ``final_distance_sem`` (its standard error over the episodes; NaN for one),
            ``passive_distance`` (the same at reset: what the passive policy, which moves
            nothing, ends with), ``success_rate``, ``mean_steps``, ``eval_episodes``.
        """
        if isinstance(num_episodes, bool) or not isinstance(num_episodes, int) or num_episodes < 1:
            raise ValueError(f"num_episodes must be a positive int, got {num_episodes!r}.")
        with set_exploration_type(exploration_type):
            runs = [self.run_episode() for _ in range(num_episodes)]
        #: the per-episode results of the last ``evaluate`` (``run_episode``'s dicts)
        self.last_episodes = runs
        mean = lambda k: sum(r[k] for r in runs) / len(runs)  # noqa: E731
        finals = torch.tensor([r["final_distance"] for r in runs], dtype=torch.float64)
        sem = float(finals.std() / len(runs) ** 0.5) if len(runs) > 1 else math.nan
        return {
            "avg_final_distance": mean("final_distance"),
            "final_distance_sem": sem,
            "passive_distance": mean("initial_distance"),
            "success_rate": mean("success"),
            "mean_steps": mean("steps"),
            "eval_episodes": num_episodes,
        }
