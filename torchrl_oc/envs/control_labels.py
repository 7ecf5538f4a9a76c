"""Ground-truth control labels for MuJoCo Fetch tasks, by counterfactual simulation.

The agent is *in control* of an object at step ``t`` when its action could change the object's
next state (thesis ch. 5; CAI paper, https://arxiv.org/abs/2106.03443). In simulation this is
checked directly: save the full MuJoCo state, step it with several distinct actions, compare the
object's next positions, restore the state, then take the real step.
:class:`CounterfactualControlWrapper` does this at every ``step`` and adds
``info["control"]`` (the label) and ``info["contact"]`` (gripper-object contact after the step),
so a TorchRL info reader turns them into ``("next", "control")`` and ``("next", "contact")``.

Restoring uses :func:`mujoco.mj_copyData` into a preallocated :class:`mujoco.MjData`: Fetch envs
read body positions (``xpos``) left over from the last ``mj_step`` (they lag the integrated
``qpos`` by one substep) when they place the mocap target, so a ``mj_setState`` +
``mj_forward`` restore changes the real step; copying the whole ``MjData`` makes the real step
bit-identical to an unwrapped env's (a test checks it).

Examples:
    >>> import torchrl_oc  # noqa: F401  (imports torchrl before mujoco)
    >>> import gymnasium as gym
    >>> import gymnasium_robotics
    >>> from torchrl_oc.envs.control_labels import CounterfactualControlWrapper
    >>> gym.register_envs(gymnasium_robotics)
    >>> env = CounterfactualControlWrapper(gym.make("FetchPickAndPlace-v4"))
    >>> _, info = env.reset(seed=0)
    >>> info["control"], info["contact"]
    (False, False)
    >>> _, _, _, _, info = env.step(env.action_space.sample())
    >>> sorted(k for k in info if k != "is_success")
    ['contact', 'control', 'control_spread']
    >>> env.close()
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import Literal

import gymnasium as gym
import mujoco
import numpy as np

__all__ = ["CounterfactualControlWrapper"]


class CounterfactualControlWrapper(gym.Wrapper):
    """Adds counterfactual control labels and contact flags to a MuJoCo Fetch env.

    At each ``step(action)`` the wrapper copies the simulation state (the whole
    :class:`mujoco.MjData`), and for each of ``num_actions`` counterfactual actions it runs the
    env's own action pipeline (``_set_action``, ``_mujoco_step``, ``_step_callback`` of
    ``env.unwrapped``) and records the next position of the object site; it restores the state
    after each one and finally takes the real step through the wrapped env. The real action's
    next object position joins the counterfactual ones, and::

        info["control"] = max_{i,j} ||x'_i - x'_j|| > tol

    i.e. *some* action would have moved the object differently. Things that move the object
    regardless of the action (gravity, a sliding object, a rotating table whose state lives in
    ``MjData``) move it the same way under every action, so the label is about the agent only.
    ``info["control_spread"]`` holds that max distance (metres), ``info["contact"]`` whether a
    gripper geom touches the object geom after the real step. Both flags are ``False`` at reset.

    Gate: when the gripper site is farther than ``gate_distance`` from the object site no
    action can reach the object within one step (the arm moves at most 5 cm per axis per step),
    so the counterfactual simulation is skipped and the label is ``False``. This makes labelling
    about as fast as the plain env while the arm is away from the object. Set
    ``gate_distance=None`` to always simulate.

    Reference: Seitzer, Schölkopf, Martius, "Causal Influence Detection for Improving
    Efficiency in Reinforcement Learning", NeurIPS 2021, https://arxiv.org/abs/2106.03443
    (their FetchPickAndPlace labels came from a reachability heuristic; these are exact up to
    ``tol`` and the chosen action set).

    Args:
        env: a gymnasium-robotics MuJoCo Fetch env (``env.unwrapped`` must have ``model``,
            ``data``, ``_set_action``, ``_mujoco_step``, ``_step_callback``), possibly wrapped
            (e.g. in a ``TimeLimit``).
        num_actions: number of counterfactual actions (besides the real one).
        action_set: ``"corners"`` uses the corners of the action box (``2**d`` of them; if
            ``num_actions`` is smaller, the first ``num_actions`` in a fixed order; if larger,
            uniform random actions are added); ``"random"`` draws ``num_actions`` uniform
            actions once, with ``seed``.
        tol: spread (metres) above which the object is counted as controlled. When nothing
            can reach the object the spread is exactly 0 (the simulation is deterministic), so
            the default 1e-6 m only has to lie below the smallest spread of a real
            interaction (``label_validation`` in ``benchmarks/results/influence_detection.json``).
        gate_distance: see above, metres; ``None`` disables the gate. The default must exceed
            the largest gripper-object distance of a controlled step (``label_validation``).
        object_site: site whose position is the object's state.
        object_geom: the object's geom (for contacts).
        contact_bodies: bodies whose geoms count as the gripper for ``info["contact"]``.
        gripper_site: site used by the gate.
        seed: seed of the random counterfactual actions.

    Returns:
        (from ``step``) the wrapped env's ``(obs, reward, terminated, truncated, info)`` with
        ``info["control"]`` (bool), ``info["control_spread"]`` (float) and
        ``info["contact"]`` (bool) added.

    Examples:
        >>> import torchrl_oc  # noqa: F401
        >>> import gymnasium as gym
        >>> import gymnasium_robotics
        >>> gym.register_envs(gymnasium_robotics)
        >>> env = CounterfactualControlWrapper(gym.make("FetchPush-v4"), num_actions=8)
        >>> env.counterfactual_actions.shape
        (8, 4)
        >>> _ = env.reset(seed=0)
        >>> _, _, _, _, info = env.step(env.action_space.sample() * 0)
        >>> info["control"]  # the object starts out of reach
        False
        >>> env.close()
    """

    def __init__(
        self,
        env: gym.Env,
        *,
        num_actions: int = 16,
        action_set: Literal["corners", "random"] = "corners",
        tol: float = 1e-6,
        gate_distance: float | None = 0.2,
        object_site: str = "object0",
        object_geom: str = "object0",
        contact_bodies: Sequence[str] = (
            "robot0:l_gripper_finger_link",
            "robot0:r_gripper_finger_link",
        ),
        gripper_site: str = "robot0:grip",
        seed: int = 0,
    ):
        super().__init__(env)
        unwrapped = env.unwrapped
        for attr in ("model", "data", "_set_action", "_mujoco_step", "_step_callback"):
            if not hasattr(unwrapped, attr):
                raise TypeError(
                    f"CounterfactualControlWrapper needs a gymnasium-robotics MuJoCo robot env "
                    f"(env.unwrapped.{attr} is missing on {type(unwrapped).__name__}); "
                    "wrap a Fetch env such as gymnasium.make('FetchPickAndPlace-v4')."
                )
        if num_actions < 1:
            raise ValueError(f"num_actions must be >= 1, got {num_actions}.")
        if action_set not in ("corners", "random"):
            raise ValueError(f"action_set must be 'corners' or 'random', got {action_set!r}.")
        if tol < 0:
            raise ValueError(f"tol must be >= 0 (metres), got {tol}.")
        if gate_distance is not None and gate_distance <= 0:
            raise ValueError(f"gate_distance must be > 0 metres or None, got {gate_distance}.")
        model = unwrapped.model
        self._object_site = self._name2id(model, mujoco.mjtObj.mjOBJ_SITE, object_site)
        self._gripper_site = self._name2id(model, mujoco.mjtObj.mjOBJ_SITE, gripper_site)
        object_geom_id = self._name2id(model, mujoco.mjtObj.mjOBJ_GEOM, object_geom)
        body_ids = [self._name2id(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in contact_bodies]
        self._object_geom = object_geom_id
        self._gripper_geoms = np.flatnonzero(np.isin(model.geom_bodyid, body_ids))
        self.tol = float(tol)
        self.gate_distance = None if gate_distance is None else float(gate_distance)
        self.counterfactual_actions = self._make_actions(
            env.action_space, num_actions, action_set, seed
        )
        self._saved = mujoco.MjData(model)

    @staticmethod
    def _name2id(model: mujoco.MjModel, kind: mujoco.mjtObj, name: str) -> int:
        idx = mujoco.mj_name2id(model, kind, name)
        if idx < 0:
            count = {
                mujoco.mjtObj.mjOBJ_SITE: model.nsite,
                mujoco.mjtObj.mjOBJ_GEOM: model.ngeom,
                mujoco.mjtObj.mjOBJ_BODY: model.nbody,
            }[kind]
            names = [mujoco.mj_id2name(model, kind, i) for i in range(count)]
            raise ValueError(
                f"The model has no {kind.name[6:].lower()} named {name!r}; "
                f"valid names: {[n for n in names if n]}."
            )
        return idx

    @staticmethod
    def _make_actions(
        space: gym.spaces.Box, num_actions: int, action_set: str, seed: int
    ) -> np.ndarray:
        low = np.asarray(space.low, dtype=np.float64)
        high = np.asarray(space.high, dtype=np.float64)
        rng = np.random.default_rng(seed)
        if action_set == "corners":
            corners = np.array(list(itertools.product((0.0, 1.0), repeat=low.shape[0])))
            actions = low + corners[:num_actions] * (high - low)
        else:
            actions = np.empty((0, low.shape[0]))
        missing = num_actions - actions.shape[0]
        if missing > 0:
            actions = np.concatenate([actions, rng.uniform(low, high, (missing, low.shape[0]))])
        return actions.astype(space.dtype)

    def _object_pos(self) -> np.ndarray:
        return self.env.unwrapped.data.site_xpos[self._object_site].copy()

    def _in_contact(self) -> bool:
        data = self.env.unwrapped.data
        ncon = data.ncon
        if ncon == 0:
            return False
        g1 = data.contact.geom1[:ncon]
        g2 = data.contact.geom2[:ncon]
        obj = self._object_geom
        grip = self._gripper_geoms
        hit = ((g1 == obj) & np.isin(g2, grip)) | ((g2 == obj) & np.isin(g1, grip))
        return bool(hit.any())

    def _within_reach(self) -> bool:
        if self.gate_distance is None:
            return True
        site_xpos = self.env.unwrapped.data.site_xpos
        dist = np.linalg.norm(site_xpos[self._gripper_site] - site_xpos[self._object_site])
        return bool(dist <= self.gate_distance)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        info = dict(info)
        info.update(control=False, control_spread=0.0, contact=False)
        return obs, info

    def step(self, action):
        unwrapped = self.env.unwrapped
        model, data = unwrapped.model, unwrapped.data
        positions = []
        if self._within_reach():
            mujoco.mj_copyData(self._saved, model, data)
            for cf_action in self.counterfactual_actions:
                unwrapped._set_action(cf_action)
                unwrapped._mujoco_step(cf_action)
                unwrapped._step_callback()
                positions.append(self._object_pos())
                mujoco.mj_copyData(data, model, self._saved)
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = dict(info)
        if positions:
            positions.append(self._object_pos())
            pos = np.stack(positions)
            spread = float(np.linalg.norm(pos[:, None] - pos[None], axis=-1).max())
        else:
            spread = 0.0
        info.update(control=spread > self.tol, control_spread=spread, contact=self._in_contact())
        return obs, reward, terminated, truncated, info
