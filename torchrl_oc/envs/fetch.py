"""Fetch tasks of gymnasium-robotics as ready TorchRL environments.

The four Fetch tasks (``FetchReach``, ``FetchPush``, ``FetchPickAndPlace``, ``FetchSlide``, all
``-v4``) come from gymnasium-robotics; this module only wraps them the way every torchrl_oc env
looks: float32 observations, ``("next", "is_success")`` as a ``[1]`` bool, a ``"step_count"``,
optional top-down pixels, and optional ground-truth control labels for CAI (computed by
counterfactual simulation in :class:`~torchrl_oc.envs.control_labels.CounterfactualControlWrapper`).

Observation layout (25-d, the same for every Fetch task; :data:`FETCH_ENTITY_SLICES`)::

    0:3   gripper position          11:14 object rotation (euler)
    3:6   object position           14:17 object linear velocity (relative to gripper)
    6:9   object - gripper position 17:20 object angular velocity
    9:11  finger positions          20:23 gripper linear velocity
                                    23:25 finger velocities

``achieved_goal`` is the object position (the gripper position for ``FetchReach``).

Examples:
    >>> from torchrl_oc.envs import make_env
    >>> env = make_env("FetchPush")
    >>> td = env.rollout(3)
    >>> td["next", "observation"].shape, td["next", "is_success"].dtype
    (torch.Size([3, 25]), torch.bool)
    >>> env.close()
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import gymnasium as gym
import gymnasium_robotics
import mujoco
import numpy as np
import torch
from torchrl.data import Categorical, Composite, Unbounded
from torchrl.envs import EnvBase, GymWrapper
from torchrl.envs.libs.gym import default_info_dict_reader

from torchrl_oc.envs._checks import check_finite_action, check_int
from torchrl_oc.envs._rendering import check_gl_backend, close_at_exit

gym.register_envs(gymnasium_robotics)

#: Which observation dims belong to which entity (see the module docstring).
FETCH_ENTITY_SLICES: dict[str, slice] = {
    "gripper": slice(0, 3),
    "object": slice(3, 6),
    "object_rel_pos": slice(6, 9),
    "gripper_state": slice(9, 11),
    "object_rot": slice(11, 14),
    "object_velp": slice(14, 17),
    "object_velr": slice(17, 20),
    "gripper_velp": slice(20, 23),
    "gripper_vel": slice(23, 25),
}

FETCH_TASKS: dict[str, str] = {
    "FetchReach": "FetchReach-v4",
    "FetchPush": "FetchPush-v4",
    "FetchPickAndPlace": "FetchPickAndPlace-v4",
    "FetchSlide": "FetchSlide-v4",
}


def _bool_spec() -> Categorical:
    return Categorical(2, shape=(1,), dtype=torch.bool)


class TypedInfoDictReader(default_info_dict_reader):
    """An info reader that casts each value to its spec's dtype and shape.

    torchrl 0.14's :class:`~torchrl.envs.libs.gym.default_info_dict_reader` writes the raw info
    value at step time (``info["is_success"]`` arrives as a float64 scalar) but the spec's zero
    at reset, so the two disagree and stacking a rollout fails. This reader always writes
    ``spec.dtype`` / ``spec.shape``; keys missing from the info get the spec's zero.

    Args:
        spec: a :class:`~torchrl.data.Composite` with one entry per info key to read.
    """

    def __init__(self, spec: Composite):
        super().__init__(list(spec.keys()), spec=spec)

    def __call__(self, info_dict, tensordict):
        for key, key_spec in self.info_spec.items():
            if key in info_dict:
                value = torch.as_tensor(info_dict[key], device=key_spec.device)
                value = value.to(key_spec.dtype).reshape(key_spec.shape)
            else:
                value = key_spec.zero()
            tensordict.set(key, value)
        return tensordict


class FetchGymWrapper(GymWrapper):
    """A :class:`~torchrl.envs.GymWrapper` that rejects non-finite actions.

    MuJoCo does not raise on a NaN or inf control: ``mj_step`` prints ``WARNING: Nan, Inf or
    huge value in QACC`` and resets the physics state (the object jumps to its default pose)
    while the episode carries on. This wrapper checks the action once per step, before
    gymnasium sees it, so the episode (simulation, time limit, step count) is unchanged and the
    env stays usable.

    Raises:
        ValueError: at ``step()``, for an action with a NaN or inf entry (the message names
            the action key and the bad entries).
    """

    def _step(self, tensordict):
        check_finite_action(tensordict.get(self.action_key), self.action_key)
        return super()._step(tensordict)


def set_fetch_camera(gym_env: gym.Env, camera: str) -> None:
    """Point the gym env's offscreen renderer at the named camera of its MuJoCo model.

    Fetch envs reject ``camera_name=``; the renderer's ``camera_id`` is the way in.

    Raises:
        ValueError: if the model has no camera of that name (the valid ones are listed).
    """
    unwrapped = gym_env.unwrapped
    model = unwrapped.model
    camera_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    if camera_id < 0:
        names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(model.ncam)]
        raise ValueError(f"Unknown camera {camera!r}; this model has cameras {names}.")
    unwrapped.mujoco_renderer.camera_id = camera_id


class FetchObservations(gym.Wrapper):
    """Float32 dict observations plus a ``"step_count"`` entry, made in numpy before TorchRL.

    Does the work of TorchRL's ``DoubleToFloat`` and ``StepCounter`` transforms (same keys,
    dtypes and shapes: ``step_count`` is ``[1]`` int64, 0 at reset) inside the gym wrapper chain,
    where it costs next to nothing; as TorchRL transforms the two took a noticeable share of a
    state-only Fetch step in a profile (``benchmarks/env_throughput.py`` measures the env as a
    whole against raw gymnasium). Truncation stays with gymnasium's ``TimeLimit``.

    Args:
        env: a gym env with a ``Dict`` observation space.
    """

    def __init__(self, env: gym.Env):
        super().__init__(env)
        try:
            max_steps = int(env.get_wrapper_attr("_max_episode_steps"))
        except AttributeError:
            max_steps = np.iinfo(np.int64).max
        spaces = {}
        for key, space in env.observation_space.spaces.items():
            if isinstance(space, gym.spaces.Box) and space.dtype == np.float64:
                low, high = space.low.astype(np.float32), space.high.astype(np.float32)
                space = gym.spaces.Box(low, high, space.shape, np.float32)
            spaces[key] = space
        spaces["step_count"] = gym.spaces.Box(0, max_steps, (1,), np.int64)
        self.observation_space = gym.spaces.Dict(spaces)
        self._step_count = 0

    def _convert(self, observation: dict) -> dict:
        out = {
            key: value.astype(np.float32) if value.dtype == np.float64 else value
            for key, value in observation.items()
        }
        out["step_count"] = np.array([self._step_count], dtype=np.int64)
        return out

    def reset(self, **kwargs):
        observation, info = self.env.reset(**kwargs)
        self._step_count = 0
        return self._convert(observation), info

    def step(self, action):
        observation, reward, terminated, truncated, info = self.env.step(action)
        self._step_count += 1
        return self._convert(observation), reward, terminated, truncated, info


def wrap_fetch_gym_env(
    gym_env: gym.Env,
    *,
    from_pixels: bool = False,
    pixels_only: bool = False,
    control_labels: bool = False,
    control_kwargs: dict | None = None,
    device: torch.device | str | None = None,
) -> GymWrapper:
    """Wrap a gymnasium-robotics-style Fetch env into a ready TorchRL env.

    Args:
        gym_env: a Fetch goal env (dict observation with ``observation``, ``achieved_goal``,
            ``desired_goal``; ``info["is_success"]``), already time-limited. For pixels it must
            have been made with ``render_mode="rgb_array"`` and the camera set.
        from_pixels: also return ``"pixels"`` ``[H, W, 3]`` uint8.
        pixels_only: return only pixels (drops the state keys).
        control_labels: wrap in
            :class:`~torchrl_oc.envs.control_labels.CounterfactualControlWrapper` and write
            ``("next", "control")``, ``("next", "contact")`` (``[1]`` bool) and
            ``("next", "control_spread")`` (``[1]`` float: metres between the farthest
            counterfactual next object positions).
        control_kwargs: keyword arguments of that wrapper.
        device: device of the TorchRL env; ``None`` (default) keeps the CPU tensors numpy
            gives and skips a per-step device move (a third of the wrapper's overhead).

    Returns:
        a :class:`FetchGymWrapper` (float32 observations, ``"step_count"``; see
        :class:`FetchObservations`; non-finite actions raise a ``ValueError`` before they reach
        the simulator). With ``from_pixels`` the gym env's renderer is closed at interpreter
        exit if nobody closed the env (no EGL errors at exit).
    """
    info_specs = {"is_success": _bool_spec()}
    if control_labels:
        from torchrl_oc.envs.control_labels import CounterfactualControlWrapper

        gym_env = CounterfactualControlWrapper(gym_env, **(control_kwargs or {}))
        info_specs.update(
            control=_bool_spec(),
            contact=_bool_spec(),
            control_spread=Unbounded(shape=(1,), dtype=torch.float32),
        )
    if from_pixels:
        check_gl_backend()  # also initialises the GL backend before the exit hook is set
        renderer = getattr(gym_env.unwrapped, "mujoco_renderer", None)
        if renderer is not None:
            close_at_exit(renderer)
    base = FetchGymWrapper(
        FetchObservations(gym_env),
        from_pixels=from_pixels,
        pixels_only=pixels_only,
        device=device,
    )
    spec = Composite(info_specs, shape=())
    base.set_info_dict_reader(TypedInfoDictReader(spec))
    return base


def make_fetch_env(
    name: str,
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
    """Build a Fetch task as a ready TorchRL env (see the module docstring for the layout).

    Args:
        name: ``"FetchReach"``, ``"FetchPush"``, ``"FetchPickAndPlace"`` or ``"FetchSlide"``.
        from_pixels: also render ``"pixels"`` (``image_size`` square, from ``camera``).
        pixels_only: keep only the pixels.
        image_size: side of the rendered image in pixels.
        camera: MuJoCo camera; ``external_camera_0`` views the table from above.
        control_labels: write counterfactual control labels (slower: one extra simulation
            step per counterfactual action).
        control_kwargs: options of the control-label wrapper.
        max_episode_steps: episode length (truncation).
        device: device of the TorchRL env; ``None`` (default) keeps the CPU tensors numpy
            gives and skips a per-step device move (a third of the wrapper's overhead).
        **gym_kwargs: passed to ``gymnasium.make`` (e.g. ``reward_type="dense"``).

    Raises:
        ValueError: for an unknown task; an ``image_size`` or ``max_episode_steps`` that is not
            an int >= 1 (e.g. ``image_size=64.5``); ``pixels_only`` without ``from_pixels``;
            ``control_kwargs`` without ``control_labels``; an unknown camera. At ``step()``,
            for an action with a NaN or inf entry (before the simulator is touched: the
            episode is unchanged, see :class:`FetchGymWrapper`).
        RuntimeError: if pixels are requested and no GL backend works (says what to install).
    """
    if name not in FETCH_TASKS:
        raise ValueError(f"Unknown Fetch task {name!r}; valid ones: {', '.join(FETCH_TASKS)}.")
    return build_fetch_env(
        functools.partial(gym.make, FETCH_TASKS[name]),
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


def build_fetch_env(
    gym_factory: Callable[..., gym.Env],
    *,
    from_pixels: bool,
    pixels_only: bool,
    image_size: int,
    camera: str,
    control_labels: bool,
    control_kwargs: dict | None,
    max_episode_steps: int,
    device: torch.device | str | None,
    **gym_kwargs,
) -> EnvBase:
    """Check the options, build the time-limited gym env and wrap it (see :func:`make_fetch_env`).

    Args:
        gym_factory: called as ``gym_factory(max_episode_steps=..., **gym_kwargs)`` (plus the
            render options when ``from_pixels``); returns a time-limited Fetch-style gym env.
        the others: as in :func:`make_fetch_env`.
    """
    image_size = check_int("image_size", image_size, minimum=1)
    max_episode_steps = check_int("max_episode_steps", max_episode_steps, minimum=1)
    if not isinstance(camera, str):
        raise ValueError(f"camera must be the name of a MuJoCo camera (a str), got {camera!r}.")
    if pixels_only and not from_pixels:
        raise ValueError("pixels_only=True needs from_pixels=True.")
    if control_kwargs and not control_labels:
        raise ValueError("control_kwargs given without control_labels=True; pass both or neither.")
    if from_pixels:
        check_gl_backend()
        gym_kwargs.update(render_mode="rgb_array", width=image_size, height=image_size)
    gym_env = gym_factory(max_episode_steps=max_episode_steps, **gym_kwargs)
    try:
        if from_pixels:
            set_fetch_camera(gym_env, camera)
    except ValueError:
        gym_env.close()
        raise
    return wrap_fetch_gym_env(
        gym_env,
        from_pixels=from_pixels,
        pixels_only=pixels_only,
        control_labels=control_labels,
        control_kwargs=control_kwargs,
        device=device,
    )
