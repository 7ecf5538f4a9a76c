"""SMORL's evaluation by composition: attempt the goal's sub-goals one at a time.

SMORL (Zadaianchuk, Seitzer & Martius, ICLR 2021, https://arxiv.org/abs/2011.14381, sec. 3.4):
the goal observation (goal image through the encoder, or the ground-truth goal state) is split
into sub-goals, one slot each; the policy attempts them one at a time (random start, then
cyclic), H steps each, skipping those already solved; the episode lasts ``(2 (N + 1) - 1) H``
steps. The metric is the average final distance of the objects to their goal positions, against
the passive policy (no movement), and success (every object within 0.05).

Two protocols (``protocol=``):

* ``"ours"`` (the default): the goal's sub-goals, an attempt ends early once its sub-goal is
  solved, the episode ends once every sub-goal is solved or after ``max_steps``;
* ``"authors"``: the protocol of the authors' code (martius-lab/SMORL,
  ``rlkit/envs/gt_wrapper.py``, ``goal_sampling_mode="reset_of_env"``): the N object sub-goals
  plus the hand's start pose (N + 1), every attempt exactly H steps, the order cyclic from a
  random first sub-goal; at each switch the sub-goals already solved are skipped, and the
  episode ends when that skipping comes back round to the sub-goal just attempted, or after
  ``max_steps`` (``(2 (N + 1) - 1) H``: 2 (N + 1) - 1 attempts).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Literal

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.envs import EnvBase, ExplorationType, set_exploration_type

from torchrl_oc.smorl.matching_reward import MatchingReward

__all__ = ["PROTOCOLS", "SubgoalComposer", "arm_subgoal"]

#: the evaluation protocols of :class:`SubgoalComposer`
PROTOCOLS = ("ours", "authors")


def arm_subgoal(
    tensordict: TensorDictBase, *, slots_key: NestedKey = "slots", index: int = 0
) -> TensorDictBase:
    """The arm where it is now as a ``[1]`` sub-goal: slot ``index`` of ``slots_key``.

    At reset this is the hand's start pose, the extra sub-goal of the authors' protocol
    (``SubgoalComposer(protocol="authors", start_subgoals_fn=arm_subgoal)``); ground-truth
    slots (:class:`~torchrl_oc.transforms.GroundTruthSlots`) put the arm in slot 0.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> slots = TensorDict({"what": torch.eye(3), "where": torch.rand(3, 2),
        ...                     "present": torch.ones(3, dtype=torch.bool)}, [3])
        >>> goal = arm_subgoal(TensorDict({"slots": slots}))
        >>> goal.batch_size, goal["what"].argmax(-1).tolist()
        (torch.Size([1]), [0])
    """
    slots = tensordict.get(slots_key)
    keys = [k for k in ("what", "where", "present") if k in slots.keys()]
    return slots[index : index + 1].select(*keys).clone()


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
    ``protocol="authors"`` runs the authors' protocol instead (see the module docstring): the
    sub-goals of ``start_subgoals_fn`` (e.g. :func:`arm_subgoal`, the hand's start pose) are
    added to the goal's, and every attempt gets its ``horizon`` steps.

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
        stop_when_solved (bool, optional): end an attempt as soon as its sub-goal is solved
            (the default of ``"ours"``), or always give it ``horizon`` steps (``False``; what
            ``"authors"`` always does, which refuses ``True``).
        protocol (str): ``"ours"`` (default) or ``"authors"`` (:data:`PROTOCOLS`).
        start_subgoals_fn (Callable[[TensorDictBase], TensorDictBase], optional): reset
            tensordict -> more sub-goals, put after the goal's (``"authors"`` only; e.g.
            :func:`arm_subgoal`). Without it the authors' protocol runs on the goal's sub-goals.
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
        >>> authors = SubgoalComposer(env, passive, gt.goal_slots, horizon=20, protocol="authors",
        ...                           start_subgoals_fn=arm_subgoal)
        >>> _ = authors.run_episode()  # 3 sub-goals: the arm (index 2) is solved where it starts
        >>> [steps for _, steps, _ in authors.last_trace if steps], len(authors.last_trace) <= 7
        ([20, 20, 20, 20, 20], True)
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
        stop_when_solved: bool | None = None,
        max_steps: int | None = None,
        protocol: Literal["ours", "authors"] = "ours",
        start_subgoals_fn: Callable[[TensorDictBase], TensorDictBase] | None = None,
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
        if protocol not in PROTOCOLS:
            raise ValueError(f"Unknown protocol={protocol!r}; choose one of {PROTOCOLS}.")
        if protocol == "authors" and stop_when_solved:
            raise ValueError(
                "protocol='authors' gives every attempt its horizon steps: leave stop_when_solved "
                "unset (or False), or use protocol='ours'."
            )
        if protocol == "ours" and start_subgoals_fn is not None:
            raise ValueError(
                "start_subgoals_fn adds the authors' extra sub-goals: use it with "
                "protocol='authors'."
            )
        if max_steps is None:
            max_steps = getattr(env, "max_episode_steps", None)
            if max_steps is None:
                raise ValueError("Pass max_steps: the env has no max_episode_steps.")
        self.env, self.policy, self.goal_slots_fn = env, policy, goal_slots_fn
        self.reward = reward if reward is not None else MatchingReward()
        self.horizon, self.max_steps = horizon, int(max_steps)
        self.protocol, self.start_subgoals_fn = protocol, start_subgoals_fn
        self.stop_when_solved = protocol == "ours" and stop_when_solved is not False
        self.slots_key, self.goal_key = slots_key, goal_key
        self.distance_key, self.success_key = distance_key, success_key
        self.generator = generator
        #: the attempts of the last episode: (sub-goal index, steps taken, solved at the visit)
        self.last_trace: list[tuple[int, int, bool]] = []
        #: the env's tensordict at reset and after each attempt of ``last_trace``
        #: (``len(last_trace) + 1`` of them): what an attempt did to its own and the other
        #: objects, and where it left the arm
        self.last_states: list[TensorDictBase] = []
        #: for each attempt of ``last_trace``, the env's tensordict one step before it ended
        #: (the state itself for a skipped visit): the objects' speed when the attempt ended
        self.last_prev_states: list[TensorDictBase] = []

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

    def _attempt(self, td: TensorDictBase, goals: TensorDictBase, current: int, steps: int):
        """Pursue sub-goal ``current`` for up to H steps (``steps`` taken so far in the
        episode); ``(td, steps of the attempt, td one step before its end)``."""
        goal = goals[current].select("what", "where")
        budget = min(self.horizon, self.max_steps - steps)
        prev, taken = td, 0
        while taken < budget:
            td.set(self.goal_key, goal.clone())
            td = self.policy(td)
            prev = td
            td = self.env.step(td).get("next")
            taken += 1
            if self.stop_when_solved and bool(self._solved(td, goals[current : current + 1])[0]):
                break
        return td, taken, prev.clone()

    @torch.no_grad()
    def run_episode(self) -> dict[str, float]:
        """One episode; returns ``initial_distance``, ``final_distance``, ``success``, ``steps``."""
        td = self.env.reset()
        states, prevs = [td.clone()], []
        initial = td.get(self.distance_key).float().mean()
        goals = self.goal_slots_fn(td)
        present = goals.get("present", None)
        if present is not None:
            goals = goals[present.bool()]
        goals = goals.select("what", "where")
        if self.start_subgoals_fn is not None:
            extra = self.start_subgoals_fn(td)
            if extra.get("present", None) is not None:
                extra = extra[extra.get("present").bool()]
            goals = torch.cat([goals, extra.select("what", "where")], 0)
        m = goals.shape[0]
        trace: list[tuple[int, int, bool]] = []
        steps = 0
        current = int(torch.randint(m, (1,), generator=self.generator)) if m else 0
        if self.protocol == "authors":
            while m and steps < self.max_steps:
                td, taken, prev = self._attempt(td, goals, current, steps)
                steps += taken
                trace.append((current, taken, False))
                states.append(td.clone())
                prevs.append(prev)
                if steps >= self.max_steps:
                    break
                # gt_wrapper.py: next sub-goal; skip solved ones; back at the one just attempted:
                # the episode is over
                just, current = current, (current + 1) % m
                solved, over = self._solved(td, goals), False
                while bool(solved[current]):
                    trace.append((current, 0, True))
                    states.append(states[-1])
                    prevs.append(states[-1])
                    current = (current + 1) % m
                    if current == just:
                        over = True
                        break
                if over:
                    break
        while self.protocol == "ours" and m and steps < self.max_steps:
            solved = self._solved(td, goals)
            if bool(solved.all()):
                break
            if bool(solved[current]):
                trace.append((current, 0, True))
                states.append(states[-1])
                prevs.append(states[-1])
                current = (current + 1) % m
                continue
            td, taken, prev = self._attempt(td, goals, current, steps)
            steps += taken
            trace.append((current, taken, False))
            states.append(td.clone())
            prevs.append(prev)
            current = (current + 1) % m
        self.last_trace, self.last_states, self.last_prev_states = trace, states, prevs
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
