"""Slide1D: a batched, pure-torch 1-D task where an agent slides an object to a goal.

The test bed of the causal-influence-detection experiments of the seed thesis ("1DSLIDE", CAI
paper, Seitzer, Schoelkopf & Martius 2021, https://arxiv.org/abs/2106.03443, sec. 5): the agent
can change the object only by colliding with it, so whether the agent is *in control* of the
object at a given step is known exactly from the dynamics and written as ``("next", "control")``.

World and dynamics (one step, all positions are centres, velocities are displacements per step)::

    walls at low < high (default -1, 1); the agent (A) is always left of the object (O):

        low |----A====O-------------goal----------| high
                  <-d->        contact distance d = half width of A + half width of O

    1. the object slides freely with Coulomb friction mu (it only ever moves right):
           v_free = max(v_o - mu, 0);  o_free = x_o + v_free
           if o_free >= high: the object hits the wall and stops (o_free = high, v_free = 0)
    2. the agent is velocity controlled, a in [-1, 1] (clipped):
           x_a* = clip(x_a + agent_speed * a, low, high - d)
    3. contact iff the agent's front reaches the freely moving object:  x_a* + d > o_free.
       On contact the agent pushes the object in front of it (kinematic push):
           x_o' = min(x_a* + d, high),   v_o' = x_a* - x_a  (the object takes the agent's velocity)
       and the object then slides on with friction in the following steps. Without contact
       x_o' = o_free, v_o' = v_free. An object at the wall has v_o' = 0.
    4. the agent stops where it is blocked: x_a' = min(x_a*, x_o' - d), v_a' = x_a' - x_a.

Control label (exact). ``x_o'`` is non-decreasing in the action and never below ``o_free``.
So if the two extreme actions give the same ``x_o'``, every action does, and then either no
action makes contact (all give ``v_o' = v_free``), or the object ends at the wall (``v_o' = 0``),
or every action pushes and ``v_o' = x_a* - x_a`` is non-decreasing in the action. Hence *some two
actions give different next object states iff the two extreme actions do*:
``control = (x_o', v_o')(a=+1) != (x_o', v_o')(a=-1)``, which the env evaluates on every step in
the same floating-point operations as the step itself (so it equals a brute-force search over
actions bit for bit). In exact arithmetic this is
``min(x_a + agent_speed, high - d) + d > o_free  and  o_free < high``: the agent's reachable
set after the step overlaps the object's free position, and the object is not pinned at the wall.
(The agent stays left of the object up to float rounding, ~1e-7.)

Observation layout (:data:`SLIDE1D_ENTITY_SLICES`): ``[agent pos, agent vel, object pos, object
vel]``; ``"achieved_goal"`` is the object position, ``"desired_goal"`` the goal position
(``[*B, 1]`` each). Reward: ``0`` if ``|x_o' - goal| < tolerance`` else ``-1``
(``("next", "is_success")`` accordingly); episodes never terminate and are truncated after
``max_episode_steps`` (30) steps. ``("next", "control")`` and ``("next", "contact")`` (the
agent pushed the object during the step) are ``[*B, 1]`` bools; at reset they are ``False``.

Examples:
    >>> from torchrl_oc.envs import make_env
    >>> env = make_env("Slide1D", batch_size=(4,), seed=0)
    >>> td = env.rollout(30)
    >>> td.shape, td["next", "observation"].shape
    (torch.Size([4, 30]), torch.Size([4, 30, 4]))
    >>> bool(td["next", "truncated"][:, -1].all()), td["next", "control"].dtype
    (True, torch.bool)
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from torchrl_oc.envs._checks import check_finite_action

#: Which observation dims belong to which entity (see the module docstring).
SLIDE1D_ENTITY_SLICES: dict[str, slice] = {
    "agent": slice(0, 2),
    "object": slice(2, 4),
    "agent_pos": slice(0, 1),
    "agent_vel": slice(1, 2),
    "object_pos": slice(2, 3),
    "object_vel": slice(3, 4),
}


def _check_finite(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}.")
    return float(value)


def _check_range(name: str, value: Sequence[float]) -> tuple[float, float]:
    try:
        lo, hi = value
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a pair (low, high), got {value!r}.") from None
    lo, hi = _check_finite(f"{name}[0]", lo), _check_finite(f"{name}[1]", hi)
    if lo > hi:
        raise ValueError(f"{name} must satisfy low <= high, got {value!r}; swap the two values.")
    return lo, hi


class Slide1DEnv(EnvBase):
    """Slide an object to a goal on a line by colliding with it; exact control labels.

    A batched, stateful, pure-torch :class:`~torchrl.envs.EnvBase` (no Python loop over the
    batch): the dynamics, the exact control label and the meaning of every entry are described
    in the module docstring of :mod:`torchrl_oc.envs.slide1d`. It is the "1DSLIDE" environment
    of the CAI paper (Seitzer, Schoelkopf & Martius, "Causal Influence Detection for Improving
    Efficiency in Reinforcement Learning", NeurIPS 2021, https://arxiv.org/abs/2106.03443), with
    simpler velocity-controlled dynamics of our own.

    At reset the agent starts uniformly in ``agent_init_range``, the object
    ``contact_distance + U(0, max_initial_gap)`` to its right (at rest, within a few agent steps
    so that random policies interact with it), and the goal uniformly in ``goal_range``.
    ``reset(td, set_state=True)`` instead takes the state from ``td`` (``observation``,
    ``desired_goal`` and, optionally, ``step_count``), e.g. for counterfactual queries.
    The env counts steps itself (``"step_count"``, StepCounter's convention): do not wrap it in
    a :class:`~torchrl.envs.StepCounter`.

    Args:
        batch_size: batch shape of the env (any shape of positive ints, e.g. ``(1024,)`` or
            ``(4, 8)``). Defaults to ``()``.
        device: device of the state and of all outputs (``None`` means ``"cpu"``). Defaults
            to ``"cpu"``.
        max_episode_steps: episode length; ``truncated`` is set at this step count. Default 30.
        agent_speed: the agent's largest displacement per step (action 1). Default 0.1.
        contact_distance: centre distance at which agent and object touch. Default 0.1.
        friction: velocity the sliding object loses per step. Default 0.01 (a push at full
            speed slides the object about 0.45 further).
        tolerance: success iff ``|object - goal| < tolerance``. Default 0.05.
        world_bounds: ``(low, high)`` walls. Default ``(-1, 1)``.
        agent_init_range: where the agent starts. Default ``(-0.9, -0.5)``.
        max_initial_gap: largest initial free gap between agent and object. Default 0.3.
        goal_range: where goals are drawn. Default ``(0.0, 0.8)``.
        seed: seed of the env's own :class:`torch.Generator`; ``None`` draws one from torch's
            global RNG (so ``torch.manual_seed`` makes the env reproducible too).
        observation_key, achieved_goal_key, desired_goal_key, action_key, reward_key,
        is_success_key, control_key, contact_key, step_count_key: where each entry is written
            (done keys are TorchRL's ``"done"``, ``"terminated"``, ``"truncated"``).

    Returns (per step, under ``"next"``): the observation entries above, ``reward``
    ``[*B, 1]`` float32, ``done`` / ``terminated`` / ``truncated`` / ``is_success`` /
    ``control`` / ``contact`` ``[*B, 1]`` bool and ``step_count`` ``[*B, 1]`` int64.

    Raises:
        ValueError: at construction, for a ``batch_size`` that is not a sequence of positive
            ints, a ``max_episode_steps`` that is not an int >= 1, a non-finite or
            non-positive ``agent_speed`` / ``tolerance``, a non-finite or negative
            ``contact_distance`` / ``friction`` / ``max_initial_gap``, a range that is not a
            finite ``(low, high)`` pair or does not fit in ``world_bounds``, or a ``seed`` that
            is not an int. At ``step()``, for an action that is not ``[*batch_size, 1]`` or has
            a NaN / inf entry (checked before the state changes: the env stays usable);
            at ``reset(set_state=True)``, for an invalid state.
        RuntimeError: at ``step()`` before the first ``reset()``.

    Examples:
        >>> import torch
        >>> from torchrl.envs.utils import check_env_specs
        >>> env = Slide1DEnv(batch_size=(2, 3), seed=1)
        >>> check_env_specs(env)
        >>> td = env.reset()
        >>> td["observation"].shape, td["desired_goal"].shape, td["step_count"].dtype
        (torch.Size([2, 3, 4]), torch.Size([2, 3, 1]), torch.int64)
        >>> td["action"] = torch.ones(2, 3, 1)
        >>> out = env.step(td)["next"]
        >>> out["reward"].shape, out["control"].shape, int(out["step_count"].max())
        (torch.Size([2, 3, 1]), torch.Size([2, 3, 1]), 1)
    """

    _supports_set_state = True

    def __init__(
        self,
        *,
        batch_size: Sequence[int] | torch.Size = (),
        device: torch.device | str | None = "cpu",
        max_episode_steps: int = 30,
        agent_speed: float = 0.1,
        contact_distance: float = 0.1,
        friction: float = 0.01,
        tolerance: float = 0.05,
        world_bounds: Sequence[float] = (-1.0, 1.0),
        agent_init_range: Sequence[float] = (-0.9, -0.5),
        max_initial_gap: float = 0.3,
        goal_range: Sequence[float] = (0.0, 0.8),
        seed: int | None = None,
        observation_key: NestedKey = "observation",
        achieved_goal_key: NestedKey = "achieved_goal",
        desired_goal_key: NestedKey = "desired_goal",
        action_key: NestedKey = "action",
        reward_key: NestedKey = "reward",
        is_success_key: NestedKey = "is_success",
        control_key: NestedKey = "control",
        contact_key: NestedKey = "contact",
        step_count_key: NestedKey = "step_count",
    ):
        batch_size = self._check_batch_size(batch_size)
        if (
            isinstance(max_episode_steps, bool)
            or not isinstance(max_episode_steps, int)
            or max_episode_steps < 1
        ):
            raise ValueError(
                f"max_episode_steps must be an int >= 1, got {max_episode_steps!r}; "
                "the paper's setting is 30."
            )
        self.agent_speed = _check_finite("agent_speed", agent_speed)
        if self.agent_speed <= 0:
            raise ValueError(f"agent_speed must be > 0, got {agent_speed!r}.")
        self.contact_distance = _check_finite("contact_distance", contact_distance)
        if self.contact_distance < 0:
            raise ValueError(f"contact_distance must be >= 0, got {contact_distance!r}.")
        self.friction = _check_finite("friction", friction)
        if self.friction < 0:
            raise ValueError(f"friction must be >= 0, got {friction!r}.")
        self.tolerance = _check_finite("tolerance", tolerance)
        if self.tolerance <= 0:
            raise ValueError(
                f"tolerance must be > 0 (success is |object - goal| < tolerance), got {tolerance!r}."
            )
        self.max_initial_gap = _check_finite("max_initial_gap", max_initial_gap)
        if self.max_initial_gap < 0:
            raise ValueError(f"max_initial_gap must be >= 0, got {max_initial_gap!r}.")
        self.low, self.high = _check_range("world_bounds", world_bounds)
        if self.high - self.low <= self.contact_distance:
            raise ValueError(
                f"world_bounds {world_bounds!r} leave no room for agent and object "
                f"(contact_distance={contact_distance}); widen the world."
            )
        self.agent_init_range = _check_range("agent_init_range", agent_init_range)
        if (
            self.agent_init_range[0] < self.low
            or self.agent_init_range[1] + self.contact_distance + self.max_initial_gap > self.high
        ):
            raise ValueError(
                f"agent_init_range {agent_init_range!r} plus contact_distance and "
                f"max_initial_gap must fit in world_bounds {world_bounds!r}; the object must "
                "start inside the world, right of the agent."
            )
        self.goal_range = _check_range("goal_range", goal_range)
        if self.goal_range[0] < self.low or self.goal_range[1] > self.high:
            raise ValueError(
                f"goal_range {goal_range!r} must lie inside world_bounds {world_bounds!r}."
            )
        self.max_episode_steps = max_episode_steps

        super().__init__(device="cpu" if device is None else device, batch_size=batch_size)
        self.observation_key = observation_key
        self.achieved_goal_key = achieved_goal_key
        self.desired_goal_key = desired_goal_key
        self.is_success_key = is_success_key
        self.control_key = control_key
        self.contact_key = contact_key
        self.step_count_key = step_count_key
        self._make_specs(action_key, reward_key)
        self._action_shape = torch.Size((*self.batch_size, 1))
        # state, [*B, 1] each; allocated by the first reset
        self._agent_pos = self._agent_vel = self._object_pos = self._object_vel = None
        self._goal = self._step_count = None
        self._generator: torch.Generator | None = None
        if seed is None:
            seed = int(torch.empty((), dtype=torch.int64).random_().item())
        elif isinstance(seed, bool) or not isinstance(seed, numbers.Integral):
            raise ValueError(f"seed must be an int or None, got {seed!r}.")
        self.set_seed(seed)

    @staticmethod
    def _check_batch_size(batch_size) -> torch.Size:
        if isinstance(batch_size, int):
            batch_size = (batch_size,)
        try:
            dims = tuple(batch_size)
        except TypeError:
            raise ValueError(
                f"batch_size must be a sequence of positive ints such as (1024,), got {batch_size!r}."
            ) from None
        if not all(isinstance(d, int) and not isinstance(d, bool) and d >= 1 for d in dims):
            raise ValueError(
                f"batch_size must contain positive ints only (e.g. (1024,) or (4, 8); () for a "
                f"single env), got {batch_size!r}."
            )
        return torch.Size(dims)

    def _make_specs(self, action_key: NestedKey, reward_key: NestedKey) -> None:
        shape = (*self.batch_size, 1)

        def bool_spec():
            return Categorical(2, shape=shape, dtype=torch.bool, device=self.device)

        self.full_observation_spec = Composite(
            {
                self.observation_key: Unbounded(
                    shape=(*self.batch_size, 4), dtype=torch.float32, device=self.device
                ),
                self.achieved_goal_key: Unbounded(
                    shape=shape, dtype=torch.float32, device=self.device
                ),
                self.desired_goal_key: Unbounded(
                    shape=shape, dtype=torch.float32, device=self.device
                ),
                self.step_count_key: Bounded(
                    0, self.max_episode_steps, shape=shape, dtype=torch.int64, device=self.device
                ),
                self.is_success_key: bool_spec(),
                self.control_key: bool_spec(),
                self.contact_key: bool_spec(),
            },
            shape=self.batch_size,
            device=self.device,
        )
        self.full_action_spec = Composite(
            {action_key: Bounded(-1.0, 1.0, shape=shape, dtype=torch.float32, device=self.device)},
            shape=self.batch_size,
            device=self.device,
        )
        self.full_reward_spec = Composite(
            {reward_key: Bounded(-1.0, 0.0, shape=shape, dtype=torch.float32, device=self.device)},
            shape=self.batch_size,
            device=self.device,
        )
        self.full_done_spec = Composite(
            done=bool_spec(),
            terminated=bool_spec(),
            truncated=bool_spec(),
            shape=self.batch_size,
            device=self.device,
        )

    # ------------------------------------------------------------------ seeding
    def _set_seed(self, seed: int | None) -> None:
        if seed is None:
            seed = int(torch.empty((), dtype=torch.int64).random_().item())
        generator = torch.Generator(device=self.device)
        generator.manual_seed(int(seed))
        self._generator = generator

    # ------------------------------------------------------------------ dynamics
    def _simulate(
        self, agent_pos: torch.Tensor, object_pos: torch.Tensor, object_vel: torch.Tensor, action
    ) -> tuple[torch.Tensor, ...]:
        """One step of the dynamics, elementwise (broadcasting) over any shape."""
        low, high, d = self.low, self.high, self.contact_distance
        v_free = (object_vel - self.friction).clamp_min(0.0)
        o_free = object_pos + v_free
        # an object reaching the wall stops there (multiplying by the mask is faster than where)
        v_free = v_free * (o_free < high)
        o_free = o_free.clamp_max(high)
        agent_star = (agent_pos + self.agent_speed * action.clamp(-1.0, 1.0)).clamp(low, high - d)
        front = agent_star + d
        contact = front > o_free
        new_object_pos = torch.where(contact, front.clamp_max(high), o_free)
        new_object_vel = torch.where(contact, agent_star - agent_pos, v_free)
        new_object_vel = new_object_vel * (new_object_pos < high)
        new_agent_pos = torch.minimum(agent_star, new_object_pos - d)
        return new_agent_pos, new_object_pos, new_object_vel, contact

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self._agent_pos is None:
            raise RuntimeError(
                "Slide1DEnv.step() was called before reset(); call env.reset() first."
            )
        action = tensordict.get(self.action_key)
        if action.shape != self._action_shape:
            raise ValueError(
                f"Expected an action of shape {tuple(self._action_shape)} (batch_size + (1,)) "
                f"in {self.action_key!r}, got {tuple(action.shape)}."
            )
        partial = tensordict.get("_step", None)
        # only the sub-envs that step must have finite actions
        if partial is not None:
            check_finite_action(
                torch.where(partial.reshape(action.shape), action, 0.0), self.action_key
            )
        else:
            check_finite_action(action, self.action_key)
        action = action.to(torch.float32)
        agent_pos, object_pos, object_vel = self._agent_pos, self._object_pos, self._object_vel
        # the taken action and the two extreme actions, evaluated in one pass: [3, *B, 1]
        actions = torch.stack([action, *self._extremes.expand(2, *action.shape)])
        new_agent, new_object, new_vel, contact = self._simulate(
            agent_pos, object_pos, object_vel, actions
        )
        control = (new_object[1] != new_object[2]) | (new_vel[1] != new_vel[2])
        new_agent, new_object, new_vel, contact = (
            new_agent[0],
            new_object[0],
            new_vel[0],
            contact[0],
        )
        new_agent_vel = new_agent - agent_pos
        step_count = self._step_count + 1
        if partial is not None:  # only the selected sub-envs move
            partial = partial.reshape(*self.batch_size, 1)
            new_agent = torch.where(partial, new_agent, agent_pos)
            new_agent_vel = torch.where(partial, new_agent_vel, self._agent_vel)
            new_object = torch.where(partial, new_object, object_pos)
            new_vel = torch.where(partial, new_vel, object_vel)
            step_count = torch.where(partial, step_count, self._step_count)
            control = control & partial
            contact = contact & partial
        self._agent_pos, self._agent_vel = new_agent, new_agent_vel
        self._object_pos, self._object_vel = new_object, new_vel
        self._step_count = step_count
        success = (new_object - self._goal).abs() < self.tolerance
        truncated = step_count >= self.max_episode_steps
        out = self._observation_td(success, control, contact)
        out.set(self.reward_key, success.to(torch.float32) - 1.0)
        out.set("done", truncated)
        out.set("terminated", torch.zeros_like(truncated))
        out.set("truncated", truncated.clone())
        return out

    def _observation_td(
        self, success: torch.Tensor, control: torch.Tensor, contact: torch.Tensor
    ) -> TensorDict:
        obs = torch.cat([self._agent_pos, self._agent_vel, self._object_pos, self._object_vel], -1)
        out = TensorDict({}, batch_size=self.batch_size, device=self.device)
        out.set(self.observation_key, obs)
        out.set(self.achieved_goal_key, self._object_pos.clone())
        out.set(self.desired_goal_key, self._goal.clone())
        out.set(self.step_count_key, self._step_count.clone())
        out.set(self.is_success_key, success)
        out.set(self.control_key, control)
        out.set(self.contact_key, contact)
        return out

    # ------------------------------------------------------------------ reset
    def _sample_state(self) -> tuple[torch.Tensor, ...]:
        gen = self._generator
        u = torch.rand((*self.batch_size, 3), generator=gen, device=gen.device).to(self.device)
        lo, hi = self.agent_init_range
        agent = lo + (hi - lo) * u[..., 0:1]
        obj = agent + self.contact_distance + self.max_initial_gap * u[..., 1:2]
        glo, ghi = self.goal_range
        goal = glo + (ghi - glo) * u[..., 2:3]
        zeros = torch.zeros_like(agent)
        return agent, zeros, obj, zeros, goal, torch.zeros_like(agent, dtype=torch.int64)

    def _state_from(self, tensordict: TensorDictBase | None) -> tuple[torch.Tensor, ...]:
        shape = (*self.batch_size, 1)
        obs = None if tensordict is None else tensordict.get(self.observation_key, None)
        goal = None if tensordict is None else tensordict.get(self.desired_goal_key, None)
        if obs is None or goal is None:
            raise ValueError(
                f"reset(set_state=True) needs {self.observation_key!r} [*B, 4] and "
                f"{self.desired_goal_key!r} [*B, 1] in the tensordict; pass them or use "
                "set_state=False."
            )
        obs = obs.to(device=self.device, dtype=torch.float32).reshape(*self.batch_size, 4)
        goal = goal.to(device=self.device, dtype=torch.float32).reshape(shape)
        agent, agent_vel, obj, obj_vel = obs.split(1, -1)
        steps = tensordict.get(self.step_count_key, None)
        if steps is None:
            steps = torch.zeros(shape, dtype=torch.int64, device=self.device)
        steps = steps.to(device=self.device, dtype=torch.int64).reshape(shape)
        problems = []
        if ((agent < self.low) | (obj > self.high)).any():
            problems.append(f"positions must lie in world_bounds ({self.low}, {self.high})")
        if (obj - agent < self.contact_distance * (1 - 1e-5) - 1e-6).any():
            problems.append(
                f"the object must be right of the agent by >= contact_distance "
                f"({self.contact_distance})"
            )
        if (obj_vel < 0).any():
            problems.append("the object velocity must be >= 0 (it only slides to the right)")
        if ((steps < 0) | (steps >= self.max_episode_steps)).any():
            problems.append(f"step_count must be in [0, {self.max_episode_steps})")
        if problems:
            raise ValueError(
                "Invalid state for reset(set_state=True): " + "; ".join(problems) + "."
            )
        return agent, agent_vel, obj, obj_vel, goal, steps

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        if kwargs.get("set_state", False):
            new = self._state_from(tensordict)
        else:
            new = self._sample_state()
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if mask is not None and self._agent_pos is not None:
            mask = mask.reshape(*self.batch_size, 1)
            old = (
                self._agent_pos,
                self._agent_vel,
                self._object_pos,
                self._object_vel,
                self._goal,
                self._step_count,
            )
            new = tuple(torch.where(mask, n, o) for n, o in zip(new, old))
        (
            self._agent_pos,
            self._agent_vel,
            self._object_pos,
            self._object_vel,
            self._goal,
            self._step_count,
        ) = new
        self._extremes = torch.tensor([1.0, -1.0], device=self.device).view(
            2, *[1] * (self.batch_dims + 1)
        )
        success = (self._object_pos - self._goal).abs() < self.tolerance
        false = torch.zeros_like(success)
        out = self._observation_td(success, false, false.clone())
        out.set("done", false.clone())
        out.set("terminated", false.clone())
        out.set("truncated", false.clone())
        return out


def make_slide1d_env(**kwargs) -> Slide1DEnv:
    """Build the ready Slide1D env (it counts steps and truncates itself; no wrapper needed).

    Args:
        **kwargs: arguments of :class:`Slide1DEnv` (``batch_size``, ``device``, ``seed`` ...).

    Returns:
        a :class:`Slide1DEnv`.

    Examples:
        >>> env = make_slide1d_env(batch_size=(8,), seed=0)
        >>> env.rollout(5)["next", "step_count"][0, :, 0].tolist()
        [1, 2, 3, 4, 5]
    """
    return Slide1DEnv(**kwargs)


__all__ = ["SLIDE1D_ENTITY_SLICES", "Slide1DEnv", "make_slide1d_env"]
