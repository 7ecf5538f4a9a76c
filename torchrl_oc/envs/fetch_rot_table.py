"""FetchRotTable: FetchPickAndPlace on a round table that turns on its own.

The CAI paper's test bed for "the object can move without the agent's control": the block lies
on a round table (radius 0.38 m) that turns by 45 degrees every 25 steps -- 20 moving steps with
a sine velocity profile, then 5 still steps -- and carries the block along by friction. Apart
from the table, the task is gymnasium-robotics' ``FetchPickAndPlace-v4`` (same robot, block,
action space, reward and success test).

**Table schedule.** With env step ``dt`` (0.04 s), cycle ``T = 25 dt`` and moving time
``T_m = 20 dt``, the angle at simulation time ``t`` is a pure function of ``t``::

    n, tau = divmod(t, T)
    theta(t) = n * 45deg + 45deg / 2 * (1 - cos(pi * min(tau, T_m) / T_m))

i.e. ``omega(tau) = (pi/4) * pi / (2 T_m) * sin(pi tau / T_m)`` while moving (integral over the
20 steps: 45 deg), 0 while still. The increment of moving step ``k`` (0..19) of a cycle is
exactly ``45deg * sin(pi/40) * sin(pi (k + 1/2) / 20)``. The table is a cylinder on a hinge
about z whose position and velocity are set from ``data.time`` before every MuJoCo substep
(angle ``theta(t)``, mean speed over the substep) and at the end of each env step (``theta(t)``,
``omega(t)``) inside ``_mujoco_step``; it touches only the block and the gripper, whose friction
it drags along. So the whole table state lives in ``MjData``: saving and restoring it (as
:class:`~torchrl_oc.envs.control_labels.CounterfactualControlWrapper` does with
``mj_copyData``) restores the table too, and counterfactual stepping with
``_set_action(a); _mujoco_step(a); _step_callback()`` moves the table exactly like ``step``.
``data.time`` is reset to 0 at every reset, so ``t`` is the time since the episode start.

Observation layout (29-d; :data:`FETCH_ROT_TABLE_ENTITY_SLICES`)::

    0:25  the 25 FetchPickAndPlace dims (see torchrl_oc.envs.fetch)
    25    sin(theta)    theta: table angle (rad) since the episode start, from the hinge qpos
    26    cos(theta)
    27    omega * dt    table angular velocity omega(t) (hinge qvel, rad/s) times the env step
                        dt (0.04 s), i.e. the angle the table would turn in one step at that
                        speed (Fetch's velocity convention); 0 while the table is still
    28    phase         time since the start of the current 25-step cycle, as a fraction of the
                        cycle: (step index mod 25) / 25, in [0, 1); the table moves while
                        phase < 0.8

``achieved_goal`` is the block position. Goals are sampled as in FetchPickAndPlace (uniform in
a 0.3 m square around the initial gripper position, in the air with probability 0.5) and
rejected unless their xy lies on the round table.

Examples:
    >>> from torchrl_oc.envs import make_env
    >>> env = make_env("FetchRotTable")
    >>> td = env.rollout(3)
    >>> td["next", "observation"].shape
    torch.Size([3, 29])
    >>> env.close()
"""

from __future__ import annotations

import math
import os
from typing import Literal

import gymnasium as gym
import gymnasium_robotics
import mujoco
import numpy as np
import torch
from gymnasium.utils.ezpickle import EzPickle
from gymnasium_robotics.envs.fetch import MujocoFetchEnv
from torchrl.envs import EnvBase

from torchrl_oc.envs._checks import check_int, check_number
from torchrl_oc.envs.fetch import FETCH_ENTITY_SLICES, build_fetch_env

#: Which observation dims belong to which entity: Fetch's 25 plus the table's 4.
FETCH_ROT_TABLE_ENTITY_SLICES: dict[str, slice] = {
    **FETCH_ENTITY_SLICES,
    "table": slice(25, 29),
}

_PICK_AND_PLACE_XML = os.path.join(
    os.path.dirname(gymnasium_robotics.__file__), "envs", "assets", "fetch", "pick_and_place.xml"
)
_TABLE_BODY = "table0"
_TABLE_JOINT = "table0:joint"
_TABLE_BIT = 2
#: Centre of the round table (m): 7 cm further from the robot than Fetch's box table (x = 1.3),
#: so that its edge (x = 0.99) stays clear of the robot's base, as in the CAI paper's code.
_TABLE_CENTER_XY = (1.37, 0.75)
_TABLE_TOUCHING_BODIES = (
    "object0",
    "robot0:gripper_link",
    "robot0:r_gripper_finger_link",
    "robot0:l_gripper_finger_link",
)
_INITIAL_QPOS = {
    "robot0:slide0": 0.405,
    "robot0:slide1": 0.48,
    "robot0:slide2": 0.0,
    "object0:joint": [1.25, 0.53, 0.4, 1.0, 0.0, 0.0, 0.0],
}


class FetchRotTableEnv(MujocoFetchEnv, EzPickle):
    """FetchPickAndPlace with a round table that periodically turns and carries the block.

    From the CAI paper, Seitzer, Schölkopf & Martius, "Causal Influence Detection for Improving
    Efficiency in Reinforcement Learning", NeurIPS 2021, https://arxiv.org/abs/2106.03443
    (environment FetchRotTable). The model is gymnasium-robotics' ``pick_and_place.xml`` with the
    box table replaced, via :class:`mujoco.MjSpec`, by a cylinder (top at z = 0.4 m, as Fetch's)
    on a z hinge (joint ``"table0:joint"``) centred at (1.37, 0.75); the hinge is driven
    kinematically from ``data.time`` (see the module docstring for the schedule and the
    observation layout). Two visual stripes on the table top make its rotation visible.

    Args:
        reward_type: ``"sparse"`` (-1/0) or ``"dense"`` (negative distance), as in Fetch.
        table_radius: radius of the round table (m).
        rotation_deg: angle turned per cycle (degrees).
        moving_steps: env steps per cycle during which the table turns (sine speed profile).
        still_steps: env steps per cycle during which it stands still.
        target_in_the_air: lift the goal above the table with probability ``p_air_goal``.
        p_air_goal: probability of a goal in the air (height uniform in [0, 0.45] m).
        obj_range: half-side of the square around the gripper where the block starts (m).
        target_range: half-side of the square around the gripper where goals are drawn (m).
        distance_threshold: success radius (m).
        **kwargs: passed to :class:`gymnasium_robotics.envs.fetch.MujocoFetchEnv`
            (``render_mode``, ``width``, ``height``, ``default_camera_config``).

    Attributes:
        table_center: xy of the table's axis (m); ``table_radius``: its radius (m).
        table_angle / table_phase: current angle (rad, from ``MjData``) and cycle phase.
        table_angle_at(t) / table_speed_at(t): the schedule, angle (rad) and speed (rad/s).

    Raises:
        ValueError: for an unknown reward type; a ``table_radius``, ``target_range`` or
            ``distance_threshold`` that is not a finite number > 0; a non-finite
            ``rotation_deg``; a ``moving_steps`` (``still_steps``) that is not an int >= 1
            (>= 0); a ``p_air_goal`` outside [0, 1]; a negative ``obj_range``, or one that
            would start the block off the table.

    Examples:
        >>> import numpy as np
        >>> env = FetchRotTableEnv()
        >>> obs, _ = env.reset(seed=0)
        >>> obs["observation"].shape
        (29,)
        >>> for _ in range(25):
        ...     obs, *_ = env.step(np.zeros(4, dtype=np.float32))
        >>> round(float(np.degrees(env.table_angle)), 3)
        45.0
        >>> env.close()
    """

    def __init__(
        self,
        reward_type: Literal["sparse", "dense"] = "sparse",
        *,
        table_radius: float = 0.38,
        rotation_deg: float = 45.0,
        moving_steps: int = 20,
        still_steps: int = 5,
        target_in_the_air: bool = True,
        p_air_goal: float = 0.5,
        obj_range: float = 0.15,
        target_range: float = 0.15,
        distance_threshold: float = 0.05,
        **kwargs,
    ):
        if reward_type not in ("sparse", "dense"):
            raise ValueError(f"reward_type must be 'sparse' or 'dense', got {reward_type!r}.")
        table_radius = check_number("table_radius", table_radius, positive=True, unit="(metres)")
        rotation_deg = check_number("rotation_deg", rotation_deg, unit="(degrees)")
        moving_steps = check_int("moving_steps", moving_steps, minimum=1)
        still_steps = check_int("still_steps", still_steps, minimum=0)
        p_air_goal = check_number("p_air_goal", p_air_goal)
        if not 0.0 <= p_air_goal <= 1.0:
            raise ValueError(f"p_air_goal is a probability in [0, 1], got {p_air_goal}.")
        obj_range = check_number("obj_range", obj_range, non_negative=True, unit="(metres)")
        target_range = check_number("target_range", target_range, positive=True, unit="(metres)")
        distance_threshold = check_number(
            "distance_threshold", distance_threshold, positive=True, unit="(metres)"
        )
        self.table_radius = float(table_radius)
        self.rotation = math.radians(rotation_deg)
        self.moving_steps = int(moving_steps)
        self.still_steps = int(still_steps)
        self.period_steps = self.moving_steps + self.still_steps
        self.p_air_goal = float(p_air_goal)
        MujocoFetchEnv.__init__(
            self,
            model_path=_PICK_AND_PLACE_XML,
            has_object=True,
            block_gripper=False,
            n_substeps=20,
            gripper_extra_height=0.2,
            target_in_the_air=target_in_the_air,
            target_offset=0.0,
            obj_range=obj_range,
            target_range=target_range,
            distance_threshold=distance_threshold,
            initial_qpos=dict(_INITIAL_QPOS),
            reward_type=reward_type,
            **kwargs,
        )
        EzPickle.__init__(
            self,
            reward_type=reward_type,
            table_radius=table_radius,
            rotation_deg=rotation_deg,
            moving_steps=moving_steps,
            still_steps=still_steps,
            target_in_the_air=target_in_the_air,
            p_air_goal=p_air_goal,
            obj_range=obj_range,
            target_range=target_range,
            distance_threshold=distance_threshold,
            **kwargs,
        )
        reach = float(np.linalg.norm(self.initial_gripper_xpos[:2] - self.table_center))
        if reach + obj_range * math.sqrt(2.0) > self.table_radius:
            raise ValueError(
                f"obj_range={obj_range} m lets the block start off the round table (radius "
                f"{self.table_radius} m, gripper {reach:.3f} m from its centre); use "
                f"obj_range <= {(self.table_radius - reach) / math.sqrt(2.0):.3f}."
            )

    # ------------------------------------------------------------------ model
    def _initialize_simulation(self):
        spec = mujoco.MjSpec.from_file(self.fullpath)
        table = spec.body(_TABLE_BODY)
        top = table.geoms[0]  # Fetch's box table: 0.5 x 0.7 x 0.4 m, top at z = 0.4
        half_height = float(top.size[2])
        table.pos = [*_TABLE_CENTER_XY, float(table.pos[2])]
        top.name = "table0"
        top.type = mujoco.mjtGeom.mjGEOM_CYLINDER
        top.size = [self.table_radius, half_height, 0.0]
        table.add_joint(name=_TABLE_JOINT, type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0.0, 0.0, 1.0])
        # Collision bit 2 is "touches the table": only the block and the gripper have it, so the
        # turning table neither rubs on the floor nor hits the robot's base (its edge comes
        # closer to the robot than Fetch's box table), which would brake it.
        top.contype, top.conaffinity = _TABLE_BIT, _TABLE_BIT
        for geom in spec.geoms:
            if geom.parent.name in _TABLE_TOUCHING_BODIES:
                geom.contype |= _TABLE_BIT
                geom.conaffinity |= _TABLE_BIT
        # two crossed visual stripes so the rotation shows in pixels (no collision, no mass)
        for i, (angle, rgba) in enumerate(
            ((0.0, [0.55, 0.55, 0.6, 1]), (90.0, [0.8, 0.7, 0.5, 1]))
        ):
            half = math.radians(angle) / 2.0
            table.add_geom(
                name=f"table0:stripe{i}",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=[self.table_radius * 0.97, 0.012, 0.001],
                pos=[0.0, 0.0, half_height + 0.0005 * (i + 1)],
                quat=[math.cos(half), 0.0, 0.0, math.sin(half)],
                rgba=rgba,
                contype=0,
                conaffinity=0,
                density=0.0,
            )
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self._model_names = self._utils.MujocoModelNames(self.model)
        self.model.vis.global_.offwidth = self.width
        self.model.vis.global_.offheight = self.height
        joint_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, _TABLE_JOINT)
        self._table_qpos_adr = int(self.model.jnt_qposadr[joint_id])
        self._table_qvel_adr = int(self.model.jnt_dofadr[joint_id])
        body_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, _TABLE_BODY)
        self.table_center = self.model.body_pos[body_id, :2].copy()
        self._env_setup(initial_qpos=self.initial_qpos)
        # episodes start at time 0 with the table at angle 0 (the schedule reads data.time)
        self.initial_time = 0.0
        self.initial_qpos = np.copy(self.data.qpos)
        self.initial_qvel = np.copy(self.data.qvel)
        self.initial_qpos[self._table_qpos_adr] = 0.0
        self.initial_qvel[self._table_qvel_adr] = 0.0

    # --------------------------------------------------------------- schedule
    def table_angle_at(self, time: float) -> float:
        """The scheduled table angle (rad) at simulation time ``time`` (s since reset)."""
        period = self.period_steps * self.dt
        moving = self.moving_steps * self.dt
        cycles = math.floor(time / period)
        tau = min(time - cycles * period, moving)
        return cycles * self.rotation + 0.5 * self.rotation * (
            1.0 - math.cos(math.pi * tau / moving)
        )

    def table_speed_at(self, time: float) -> float:
        """The scheduled angular velocity (rad/s) at simulation time ``time``: the derivative."""
        period = self.period_steps * self.dt
        moving = self.moving_steps * self.dt
        tau = time - math.floor(time / period) * period
        if tau >= moving:
            return 0.0
        return 0.5 * self.rotation * math.pi / moving * math.sin(math.pi * tau / moving)

    @property
    def table_angle(self) -> float:
        """The table's current angle (rad), read from the hinge in ``MjData``."""
        return float(self.data.qpos[self._table_qpos_adr])

    @property
    def table_phase(self) -> float:
        """Time since the start of the current cycle as a fraction of the cycle, in [0, 1)."""
        step = int(round(self.data.time / self.dt))
        return (step % self.period_steps) / self.period_steps

    def _drive_table(self, time: float, substep: float) -> None:
        """Put the hinge on the schedule: angle at ``time``, mean speed over the next substep."""
        angle = self.table_angle_at(time)
        self.data.qpos[self._table_qpos_adr] = angle
        self.data.qvel[self._table_qvel_adr] = (
            self.table_angle_at(time + substep) - angle
        ) / substep

    # ------------------------------------------------------------- RobotEnv
    def _mujoco_step(self, action=None):
        substep = self.model.opt.timestep
        for _ in range(self.n_substeps):
            self._drive_table(self.data.time, substep)
            mujoco.mj_step(self.model, self.data)
        # end the step exactly on the schedule (the block's contact may have nudged the hinge
        # by ~1e-9 rad); the next substep overwrites these anyway
        self.data.qpos[self._table_qpos_adr] = self.table_angle_at(self.data.time)
        self.data.qvel[self._table_qvel_adr] = self.table_speed_at(self.data.time)

    def _reset_sim(self):
        super()._reset_sim()
        self.data.qpos[self._table_qpos_adr] = self.table_angle_at(self.data.time)
        self.data.qvel[self._table_qvel_adr] = self.table_speed_at(self.data.time)
        mujoco.mj_forward(self.model, self.data)
        return True

    def _get_obs(self):
        obs = super()._get_obs()
        angle = self.table_angle
        table_state = np.array(
            [
                math.sin(angle),
                math.cos(angle),
                float(self.data.qvel[self._table_qvel_adr]) * self.dt,
                self.table_phase,
            ]
        )
        obs["observation"] = np.concatenate([obs["observation"], table_state])
        return obs

    def _sample_goal(self):
        # FetchPickAndPlace's rule, rejected until the goal's xy lies on the round table
        while True:
            goal = self.initial_gripper_xpos[:3] + self.np_random.uniform(
                -self.target_range, self.target_range, size=3
            )
            if np.linalg.norm(goal[:2] - self.table_center) <= self.table_radius:
                break
        goal[2] = self.height_offset
        if self.target_in_the_air and self.np_random.uniform() < self.p_air_goal:
            goal[2] += self.np_random.uniform(0, 0.45)
        return goal.copy()


def make_fetch_rot_table_env(
    *,
    from_pixels: bool = False,
    pixels_only: bool = False,
    image_size: int = 64,
    camera: str = "external_camera_0",
    control_labels: bool = False,
    control_kwargs: dict | None = None,
    max_episode_steps: int = 50,
    device: torch.device | str | None = None,
    **gym_kwargs,
) -> EnvBase:
    """Build FetchRotTable as a ready TorchRL env (29-d observation, see the module docstring).

    Args:
        from_pixels: also render ``"pixels"`` ``[image_size, image_size, 3]`` uint8 from
            ``camera``.
        pixels_only: keep only the pixels.
        image_size: side of the rendered image in pixels.
        camera: MuJoCo camera; ``external_camera_0`` views the table from above.
        control_labels: write counterfactual ``("next", "control")`` / ``("next", "contact")``
            labels (see :func:`torchrl_oc.envs.fetch.wrap_fetch_gym_env`).
        control_kwargs: options of the control-label wrapper.
        max_episode_steps: episode length (truncation); 50 = two table cycles.
        device: device of the TorchRL env.
        **gym_kwargs: passed to :class:`FetchRotTableEnv` (``reward_type``, ``table_radius``...).

    Returns:
        a :class:`~torchrl_oc.envs.fetch.FetchGymWrapper` env with float32 observations,
        ``("next", "is_success")`` and ``"step_count"``.

    Raises:
        ValueError: for a bad size, episode length or camera, or pixels_only without pixels
            (see :func:`torchrl_oc.envs.fetch.make_fetch_env`), a bad argument of
            :class:`FetchRotTableEnv`; at ``step()``, for an action with a NaN or inf entry
            (before the simulator is touched).
        RuntimeError: if pixels are requested and no GL backend works (says what to install).

    Examples:
        >>> env = make_fetch_rot_table_env(max_episode_steps=10)
        >>> env.observation_spec["observation"].shape
        torch.Size([29])
        >>> env.close()
    """
    return build_fetch_env(
        _time_limited_rot_table,
        from_pixels=from_pixels,
        pixels_only=pixels_only,
        image_size=image_size,
        camera=camera,
        control_labels=control_labels,
        control_kwargs=control_kwargs,
        max_episode_steps=max_episode_steps,
        device=device,
        **gym_kwargs,
    )


def _time_limited_rot_table(*, max_episode_steps: int, **kwargs) -> gym.Env:
    return gym.wrappers.TimeLimit(FetchRotTableEnv(**kwargs), max_episode_steps)


__all__ = ["FETCH_ROT_TABLE_ENTITY_SLICES", "FetchRotTableEnv", "make_fetch_rot_table_env"]
