"""MultiObjectRearrange: the SMORL multi-object push / rearrange task on the MuJoCo Fetch arm.

A Fetch robot (gymnasium-robotics assets) pushes 1 to 4 distinctly coloured pucks on a table to
their goal positions. It is the MuJoCo counterpart of the Sawyer tasks of SMORL
(Zadaianchuk, Seitzer & Martius, "Self-supervised Visual Reinforcement Learning with
Object-centric Representations", ICLR 2021, https://arxiv.org/abs/2011.14381): ``mode="push"``
has fixed start positions, ``mode="rearrange"`` random ones; goals are always random. The goal
is given as per-object positions (``"desired_goal"``) and, for image-based agents, as a goal
image (``"goal_pixels"``: the scene with every puck at its goal).

The env is a native :class:`torchrl.envs.EnvBase` (unbatched; batch with ``SerialEnv`` /
``ParallelEnv``). Keys (all configurable):

=========================  ==================  ==============================================
key                        shape, dtype        content
=========================  ==================  ==============================================
``"observation"``          [10 + 6N] float32   see :func:`observation_slices`
``("objects","position")`` [N, 2] float32      puck xy (the ``"objects"`` sub-td has shape [N])
``"achieved_goal"``        [N, 2] float32      puck xy
``"desired_goal"``         [N, 2] float32      goal xy of each puck
``"object_distance"``      [N] float32         xy distance of each puck to its goal
``"is_success"``           [1] bool            every puck within ``distance_threshold``
``"step_count"``           [1] int64           steps since reset (StepCounter convention)
``"pixels"``               [H, W, 3] uint8     top-down RGB (``from_pixels=True``)
``"segmentation"``         [H, W] int64        0 background, k+1 puck k, N+1 robot
``"goal_pixels"``          [H, W, 3] uint8     RGB with the pucks at their goals (constant)
``"goal_segmentation"``    [H, W] int64        ids of ``goal_pixels`` (segmentation + goal)
``"control"``              [N] bool            per puck: could the action at t change its
                                               next xy? (``control_labels=True``)
``"contact"``              [N] bool            per puck: touching the robot
                                               (``control_labels=True``)
``("next","reward")``      [1] float32         ``-sum_k distance_k`` (see ``reward_type``)
=========================  ==================  ==============================================

Done flags: ``terminated`` only with ``terminate_on_success=True``; ``truncated`` after
``max_episode_steps`` steps (default ``(2 (N + 1) - 1) * H`` with H = 20 for rearrange and 15
for push, the SMORL evaluation horizon).

Examples:
    >>> from torchrl_oc.envs.multi_object_rearrange import make_multi_object_rearrange_env
    >>> env = make_multi_object_rearrange_env(n_objects=2)
    >>> td = env.rollout(3)
    >>> td["next", "reward"].shape, td["desired_goal"].shape, td["objects", "position"].shape
    (torch.Size([3, 1]), torch.Size([3, 2, 2]), torch.Size([3, 2, 2]))
    >>> env.close()
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import Literal

import mujoco
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from torchrl_oc.envs._checks import (
    check_finite_action,
    check_image_size,
    check_int,
    check_number,
)
from torchrl_oc.envs._rearrange_scene import (
    HAND_RANGE,
    HAND_START_XY,
    MAX_HAND_RANGE,
    MAX_OBJECTS,
    PUCK_RADIUS,
    PUSH_STARTS,
    SCENES,
    TABLE_CENTER,
    TABLE_HALF_EXTENT,
    RearrangeSim,
    SceneRenderer,
    check_rgba,
    observation_slices,
)
from torchrl_oc.envs._rendering import check_gl_backend, close_at_exit

__all__ = [
    "MultiObjectRearrangeEnv",
    "make_multi_object_rearrange_env",
    "observation_slices",
]

_MODES = ("rearrange", "push")
_HAND_STARTS = ("fixed", "random")
_ACTION_MODES = ("xy", "full")
_REWARD_TYPES = ("sum", "mean", "sparse")
_CAMERAS = ("top", "top_perspective")
#: centre distance between two sampled pucks (starts, and goals): clear of each other by 2 cm
_MIN_SEPARATION = 2 * PUCK_RADIUS + 0.02
#: distance of the sampled starts from the gripper's start position
_HAND_CLEARANCE = 0.08
#: candidate placements drawn at once / in all by one call of ``_sample_xy``
_SAMPLE_BATCH, _SAMPLE_TRIES = 64, 2048
#: layouts drawn (with a fixed seed) at construction to check that the pucks fit
_FEASIBILITY_LAYOUTS = 16


def _as_key(key: NestedKey) -> NestedKey:
    if isinstance(key, tuple) and len(key) == 1:
        return key[0]
    return key


def _positive_pair(name: str, value) -> np.ndarray:
    """``value`` as two positive finite half extents (x, y) in metres, or a clear error."""
    try:
        hx, hy = value
    except (TypeError, ValueError):
        raise ValueError(
            f"{name} must be a pair (x, y) of half extents in metres, got {value!r}."
        ) from None
    return np.array(
        [
            check_number(f"{name}[0]", hx, positive=True, unit="(metres)"),
            check_number(f"{name}[1]", hy, positive=True, unit="(metres)"),
        ]
    )


class MultiObjectRearrangeEnv(EnvBase):
    """Push 1 to 4 pucks to goal positions with the Fetch arm (SMORL's multi-object tasks).

    Reference: Zadaianchuk, Seitzer & Martius, "Self-supervised Visual Reinforcement Learning
    with Object-centric Representations", ICLR 2021, https://arxiv.org/abs/2011.14381
    (Push and Rearrange with 1-4 objects, 2-d position-delta actions, 64x64 images).

    The arm is driven like gymnasium-robotics Fetch (mocap weld, 20 substeps of 0.002 s).
    Each reset restores the arm to its start pose (gripper at xy (1.10, 0.75), the robot's edge
    of the table, where the arm hides little of the table from the top camera) and samples
    goals uniformly in the object area, rejection-sampled so that no two goals overlap and
    every puck's goal is at least ``min_goal_distance`` from its start (no episode starts
    solved); ``mode="rearrange"`` samples the starts first, the same way (no two overlap, all
    clear of the gripper), ``mode="push"`` uses fixed starts. The object area is ``TABLE_CENTER +- object_range``
    (x 1.15-1.45, y 0.5-1.0 by default; the table spans x 1.05-1.55, y 0.4-1.1). The gripper
    target is clipped to x 1.10-1.50, y 0.45-1.05 by default (``hand_range``) and invisible
    rims along the table edges keep the pucks on the table; the rims stop pucks only.

    Args:
        n_objects: number of pucks, 1 to 4 (red, green, blue, yellow in object order).

    Keyword Args:
        mode: ``"rearrange"`` (random starts) or ``"push"`` (fixed starts).
        hand_start: ``"fixed"`` (the gripper starts at xy (1.10, 0.75), default) or
            ``"random"``: uniform in the gripper's box (``hand_range``), the pucks'
            starts at least 8 cm from it (in ``"push"`` mode the gripper is resampled until it
            is clear of the fixed starts). The arm is driven there (300 physics substeps) with
            the pucks off the table, so a reset costs about eight env steps
            (``benchmarks/results/multi_object_rearrange_reset.json``). For training
            goal-conditioned policies that must also act from where an earlier sub-goal left
            the arm (SMORL's evaluation by composition).
        hand_range: half extents (x, y) in metres of the gripper's box around the table
            centre (1.30, 0.75). Default ``(0.20, 0.30)``: x 1.10-1.50, y 0.45-1.05, 5 cm
            inside the table edges, so that the gripper cannot get behind a puck pushed
            against a rim. From ``(0.27, 0.37)`` on it can (the rims do not stop the robot):
            no puck is then out of the gripper's reach, as in the SMORL release's env, which
            keeps its pucks inside the hand's box. x at least 0.20 (the fixed start), at
            most ``(0.28, 0.40)``: the arm's reach at the push height.
        rim_range: half extents (x, y) in metres, around the table centre, of the invisible
            rims that keep the pucks in (they stop pucks only). Default: the table's half
            extents ``(0.25, 0.35)``. At most those, and wide enough for ``object_range``
            plus the puck radius (0.035). For example ``rim_range=(0.2, 0.3)`` with
            ``hand_range=(0.25, 0.35)`` lets the gripper get 5 cm behind a puck at any rim.
        rim_clamp: after each step, set a puck the gripper has squeezed into a rim back
            against it (default). The mocap-driven arm pushes with any force, and without this
            a puck pressed against a rim went through it in 1.3-2.3 % of the steps of
            saturated random actions when the gripper's box reaches the rims (0.1 % with the
            default workspace; ``benchmarks/results/multi_object_rearrange_rims.json``).
            ``False``: no clamp (pucks can be pressed through a rim).
        chain_episodes: episodes that share one physical reset, >= 1 (default 1: every reset
            restores the start pose). With ``k > 1`` a reset that follows a truncated episode
            keeps the arm and the pucks where that episode left them (velocities included) and
            samples only new goals, away from the pucks' current positions; after ``k``
            episodes in a row, after a terminated episode, or on a reset in mid-episode, the
            next reset is a full one. For training sub-goal policies from the states that
            earlier sub-goals leave behind, as SMORL's evaluation by composition meets them
            (``k = 2 N - 1`` episodes of ``H`` steps are one composition's worth).
        action_mode: ``"xy"``: 2-d action in [-1, 1] moving the gripper by
            ``action * action_scale`` in the table plane; the gripper is held at puck height
            and its fingers closed (as in SMORL). ``"full"``: the 4-d Fetch action (dx, dy, dz,
            finger opening), fingers actuated. The gripper target is kept above the table.
        from_pixels: write ``pixels_key``, a top-down RGB image.
        segmentation: write ``segmentation_key``, per-pixel entity ids (0 background, k + 1
            for puck k, ``n_objects + 1`` for the robot) from MuJoCo segmentation rendering.
        goal_pixels: write ``goal_pixels_key``, the scene rendered once per reset with every
            puck at its goal (constant during the episode). Defaults to ``from_pixels``.
            With ``segmentation`` also writes ``goal_segmentation_key``.
        image_size: ``int`` or ``(height, width)`` of the images. Default 64.
        camera: ``"top"`` (orthographic, the whole table) or ``"top_perspective"``.
        camera_zoom: magnification of both cameras, > 0 (default 1: ``"top"`` sees a 0.74 m
            square). ``"top"`` then sees a ``0.74 / camera_zoom`` m square around the same
            centre and ``"top_perspective"`` gets ``tan(fovy / 2)`` divided by it. 1.25 still
            shows the whole object area (x 1.15-1.45, y 0.5-1.0) and makes a puck 1.6x as
            many pixels (for slot encoders, which find small objects hard).
        robot_rgba: draw the whole robot in this one matte colour (4 floats in [0, 1], for
            example ``(0.08, 0.08, 0.08, 1)``) instead of Fetch's greys, white and blue;
            ``None`` (default) keeps Fetch's look. A one-coloured arm is one colour-uniform
            region for slot encoders (see ``benchmarks/object_discovery.py``). Rendering only.
        scene: ``"plain"`` (default: grey floor, white table, one-coloured pucks, one light)
            or ``"textured"``: a scene that is hard for pixel reconstruction
            (:class:`~torchrl_oc.envs._rearrange_scene.TexturedLook`): checker, gradient and
            noise textures on the floor and the table, pucks of two colours, 8 flat coloured
            patches on the table (background in the segmentation), Fetch's own robot colours
            (unless ``robot_rgba``) and a random key light plus a coloured spot light. Each
            full reset draws the episode's look (textures, tints, patches, lights) from a
            generator of its own, seeded by :meth:`set_seed`: the same seed gives the same
            frames, and the physics and the layouts are those of ``"plain"`` with that seed.
            Rendering only (``benchmarks/results/object_discovery_textured_frames.png``).
        scene_seed: seed of the textured look's texture set (int >= 0; ``"textured"`` only).
        goal_hide_arm: render the goal image with the robot moved out of view (default) or
            where it is at the start.
        max_episode_steps: truncation horizon; ``None`` gives ``(2 (n_objects + 1) - 1) * H``
            with H = 20 (rearrange) or 15 (push).
        reward_type: ``"sum"`` (default): ``-sum_k d_k`` of the xy object-goal distances
            after the step; ``"mean"``: ``-mean_k d_k``; ``"sparse"``: ``-1`` unless every
            puck is within ``distance_threshold``, then ``0``.
        distance_threshold: success radius per puck in metres (0.05).
        min_goal_distance: smallest start-goal distance of each puck at reset, in metres;
            ``None`` (default) gives ``2 * distance_threshold``. Any value >=
            ``distance_threshold`` makes ``is_success`` false at every reset; 0 samples goals
            independently of the starts (the behaviour before this option).
        terminate_on_success: set ``terminated`` when all pucks are at their goals.
        object_range: half extents (x, y) in metres of the area where starts and goals are
            sampled, centred on the table. Default ``(0.15, 0.25)``; at most
            ``(0.215, 0.315)`` (the pucks stay on the table), and large enough for the pucks.
        action_scale: metres of gripper motion per unit action, > 0 (Fetch: 0.05).
        n_substeps: MuJoCo steps of 0.002 s per control step, >= 1 (default 20, Fetch's
            0.04 s). The SMORL release's Sawyer steps 50 (0.1 s), so the gripper reaches its
            target more slowly. Resets drive the arm with 20, so starts are the same for any
            value; observation velocities are scaled by the control period.
        control_labels: write ground-truth per-object control labels ``control_key`` ([N]
            bool) and gripper-puck contacts ``contact_key`` ([N] bool), by counterfactual
            simulation like :class:`torchrl_oc.envs.control_labels.CounterfactualControlWrapper`
            does for Fetch: before each step the full ``MjData`` is copied, stepped with each
            corner of the action box (4 in ``"xy"`` mode, 16 in ``"full"``) and restored, then
            the real step is taken; puck k is controlled when its next xy differs by more than
            ``control_tol`` between these outcomes. ``False`` at reset.
        control_tol: metres, see ``control_labels``.
        hand_where: write ``hand_where_key`` ([2] float32): the grip site's position in the
            image (:meth:`image_coordinates`, the slot ``where`` convention), i.e. the robot's
            proprioception placed in camera coordinates, for anchoring occluded slots to the
            gripper (:class:`~torchrl_oc.transforms.SlotEntities` ``anchor_key``).
        control_gate_distance: skip the counterfactual steps (labels ``False``) when the grip
            site is farther than this (metres) from every puck; ``None`` always simulates.
        observation_key, achieved_goal_key, desired_goal_key, objects_position_key,
        object_distance_key, is_success_key, step_count_key, pixels_key, segmentation_key,
        goal_pixels_key, goal_segmentation_key, control_key, contact_key, hand_where_key:
            output keys
            (defaults in the module table).
        device: device of the output tensors.

    Raises:
        TypeError: if ``n_objects`` is not an int.
        ValueError: at construction, for an unknown option; an ``image_size`` that is not an
            int or a pair of ints >= 1 (e.g. ``"64"`` or ``(0.5, 64)``); a non-int or
            non-positive ``max_episode_steps``; a non-finite or non-positive
            ``distance_threshold``, ``action_scale`` or ``control_gate_distance``; a negative
            ``min_goal_distance`` or ``control_tol``; an ``object_range`` that is not two
            finite numbers >= 0, that reaches off the table, or in which the pucks (and their
            goals, ``min_goal_distance`` from their starts) do not fit -- checked by sampling
            layouts at construction, so that ``reset()`` does not fail later; a
            ``hand_range`` that is not two positive numbers or is outside the arm's reach.
            At ``step()``, for an action of the wrong shape or with a NaN / inf entry (checked
            before the simulator is touched: the episode is unchanged and the env stays usable).
        RuntimeError: at ``step()`` before the first ``reset()``.

    Returns (per step, under ``"next"``): the keys of the module docstring, ``"reward"`` and
    ``"done"`` / ``"terminated"`` / ``"truncated"``.

    Examples:
        >>> env = MultiObjectRearrangeEnv(3, mode="push")
        >>> _ = env.set_seed(0)
        >>> td = env.reset()
        >>> td["observation"].shape, td["object_distance"].shape, env.max_episode_steps
        (torch.Size([28]), torch.Size([3]), 105)
        >>> td = env.rand_step(td)
        >>> bool(td["next", "reward"] <= 0)
        True
        >>> env.close()
    """

    def __init__(
        self,
        n_objects: int = 2,
        *,
        mode: Literal["rearrange", "push"] = "rearrange",
        action_mode: Literal["xy", "full"] = "xy",
        hand_start: Literal["fixed", "random"] = "fixed",
        hand_range: tuple[float, float] | None = None,
        rim_range: tuple[float, float] | None = None,
        rim_clamp: bool = True,
        chain_episodes: int = 1,
        from_pixels: bool = False,
        segmentation: bool = False,
        goal_pixels: bool | None = None,
        image_size: int | tuple[int, int] = 64,
        camera: Literal["top", "top_perspective"] = "top",
        camera_zoom: float = 1.0,
        robot_rgba: Sequence[float] | None = None,
        scene: Literal["plain", "textured"] = "plain",
        scene_seed: int = 0,
        goal_hide_arm: bool = True,
        max_episode_steps: int | None = None,
        reward_type: Literal["sum", "mean", "sparse"] = "sum",
        distance_threshold: float = 0.05,
        min_goal_distance: float | None = None,
        terminate_on_success: bool = False,
        object_range: tuple[float, float] = (0.15, 0.25),
        action_scale: float = 0.05,
        n_substeps: int = 20,
        control_labels: bool = False,
        control_tol: float = 1e-6,
        control_gate_distance: float | None = 0.2,
        hand_where: bool = False,
        observation_key: NestedKey = "observation",
        achieved_goal_key: NestedKey = "achieved_goal",
        desired_goal_key: NestedKey = "desired_goal",
        objects_position_key: NestedKey = ("objects", "position"),
        object_distance_key: NestedKey = "object_distance",
        is_success_key: NestedKey = "is_success",
        step_count_key: NestedKey = "step_count",
        pixels_key: NestedKey = "pixels",
        segmentation_key: NestedKey = "segmentation",
        goal_pixels_key: NestedKey = "goal_pixels",
        goal_segmentation_key: NestedKey = "goal_segmentation",
        control_key: NestedKey = "control",
        contact_key: NestedKey = "contact",
        hand_where_key: NestedKey = "hand_where",
        device: torch.device | str = "cpu",
    ) -> None:
        if isinstance(n_objects, bool) or not isinstance(n_objects, (int, np.integer)):
            raise TypeError(f"n_objects must be an int in 1..{MAX_OBJECTS}, got {n_objects!r}.")
        if not 1 <= n_objects <= MAX_OBJECTS:
            raise ValueError(
                f"n_objects must be in 1..{MAX_OBJECTS} (one colour per puck), got {n_objects}."
            )
        for name, value, valid in (
            ("mode", mode, _MODES),
            ("action_mode", action_mode, _ACTION_MODES),
            ("hand_start", hand_start, _HAND_STARTS),
            ("reward_type", reward_type, _REWARD_TYPES),
            ("camera", camera, _CAMERAS),
            ("scene", scene, SCENES),
        ):
            if value not in valid:
                raise ValueError(f"Unknown {name}={value!r}; choose one of {valid}.")
        image_size = check_image_size("image_size", image_size)
        if max_episode_steps is not None:
            max_episode_steps = check_int("max_episode_steps", max_episode_steps, minimum=1)
        chain_episodes = check_int("chain_episodes", chain_episodes, minimum=1)
        scene_seed = check_int("scene_seed", scene_seed, minimum=0)
        distance_threshold = check_number(
            "distance_threshold", distance_threshold, positive=True, unit="(metres)"
        )
        if min_goal_distance is None:
            min_goal_distance = 2.0 * distance_threshold
        min_goal_distance = check_number(
            "min_goal_distance", min_goal_distance, non_negative=True, unit="(metres)"
        )
        action_scale = check_number("action_scale", action_scale, positive=True, unit="(metres)")
        n_substeps = check_int("n_substeps", n_substeps, minimum=1)
        camera_zoom = check_number("camera_zoom", camera_zoom, positive=True, unit="(a factor)")
        rim_range = self._check_rim_range(rim_range)
        object_range = self._check_object_range(object_range, rim_range)
        hand_range = self._check_hand_range(hand_range)
        if robot_rgba is not None:
            robot_rgba = tuple(check_rgba(robot_rgba).tolist())
        control_tol = check_number("control_tol", control_tol, non_negative=True, unit="(metres)")
        if control_gate_distance is not None:
            control_gate_distance = check_number(
                "control_gate_distance", control_gate_distance, positive=True, unit="(metres)"
            )
        if goal_pixels is None:
            goal_pixels = from_pixels
        self._render_any = from_pixels or segmentation or goal_pixels
        if self._render_any:
            check_gl_backend()

        super().__init__(device=device, batch_size=())
        self.n_objects = int(n_objects)
        self.mode = mode
        self.action_mode = action_mode
        self.hand_start = hand_start
        self.chain_episodes = chain_episodes
        self.from_pixels = bool(from_pixels)
        self.segmentation = bool(segmentation)
        self.goal_pixels = bool(goal_pixels)
        self.image_size = image_size
        self.camera = camera
        self.camera_zoom = camera_zoom
        self.goal_hide_arm = goal_hide_arm
        horizon = 20 if mode == "rearrange" else 15
        self.max_episode_steps = (
            int(max_episode_steps)
            if max_episode_steps is not None
            else (2 * (self.n_objects + 1) - 1) * horizon
        )
        self.reward_type = reward_type
        self.distance_threshold = distance_threshold
        self.min_goal_distance = min_goal_distance
        self.terminate_on_success = terminate_on_success
        self.object_range = object_range
        keys = {
            "observation": observation_key,
            "achieved_goal": achieved_goal_key,
            "desired_goal": desired_goal_key,
            "objects_position": objects_position_key,
            "object_distance": object_distance_key,
            "is_success": is_success_key,
            "step_count": step_count_key,
            "pixels": pixels_key,
            "segmentation": segmentation_key,
            "goal_pixels": goal_pixels_key,
            "goal_segmentation": goal_segmentation_key,
            "control": control_key,
            "contact": contact_key,
            "hand_where": hand_where_key,
        }
        self._keys = {k: _as_key(v) for k, v in keys.items()}

        self.sim = RearrangeSim(
            self.n_objects,
            action_mode=action_mode,
            action_scale=action_scale,
            offscreen_size=max(image_size),
            hand_range=hand_range,
            rim_range=rim_range,
            scene=scene,
            scene_seed=scene_seed,
        )
        self.sim.keep_pucks_inside_rims = bool(rim_clamp)
        #: substeps per control step (resets keep the sim's 20, see ``_reset``)
        self.n_substeps = n_substeps
        self.sim.n_substeps, self.sim.dt = n_substeps, n_substeps * self.sim.model.opt.timestep
        self.hand_range = hand_range
        self.rim_range = rim_range
        if camera_zoom != 1.0:
            self._zoom_cameras(camera_zoom)
        self.robot_rgba = robot_rgba
        self.scene, self.scene_seed = scene, scene_seed
        self._look_rng = np.random.default_rng()  # the textured look's draws (set_seed)
        if robot_rgba is not None:
            self.sim.paint_robot(robot_rgba)
        self.control_labels = bool(control_labels)
        self.control_tol = float(control_tol)
        self.control_gate_distance = control_gate_distance
        self.hand_where = bool(hand_where)
        corners = np.array(list(itertools.product((-1.0, 1.0), repeat=self.sim.action_dim)))
        #: the counterfactual actions of ``control_labels`` (corners of the action box)
        self.counterfactual_actions = corners
        self._renderer: SceneRenderer | None = None
        self._rng = np.random.default_rng()
        self._steps = 0
        self._needs_reset = True
        self._chained = 0  # episodes since the last full reset, less one
        self._truncated = False  # the last step truncated the episode (and did not terminate)
        self._goal = np.zeros((self.n_objects, 2))
        self._goal_images: dict[str, torch.Tensor] = {}
        self._check_layouts_fit()
        self._make_specs()

    def _zoom_cameras(self, zoom: float) -> None:
        model = self.sim.model
        top, persp = model.camera("top").id, model.camera("top_perspective").id
        model.cam_fovy[top] = model.cam_fovy[top] / zoom  # orthographic: the extent in metres
        half = np.deg2rad(model.cam_fovy[persp]) / 2.0
        model.cam_fovy[persp] = np.rad2deg(2.0 * np.arctan(np.tan(half) / zoom))

    # -- argument checks ------------------------------------------------------------------
    @staticmethod
    def _check_object_range(object_range, rim_range: np.ndarray) -> np.ndarray:
        try:
            rx, ry = object_range
        except (TypeError, ValueError):
            raise ValueError(
                f"object_range must be a pair (x, y) of half extents in metres, got "
                f"{object_range!r}."
            ) from None
        rx = check_number("object_range[0]", rx, non_negative=True, unit="(metres)")
        ry = check_number("object_range[1]", ry, non_negative=True, unit="(metres)")
        out = np.array([rx, ry])
        largest = rim_range - PUCK_RADIUS
        if (out > largest + 1e-12).any():
            raise ValueError(
                f"object_range={object_range!r} puts pucks off the table or across its rims; "
                f"the largest is {tuple(np.round(largest, 3).tolist())} (the rims' half "
                f"extents {tuple(np.round(rim_range, 3).tolist())} less the puck radius "
                f"{PUCK_RADIUS}): shrink object_range or widen rim_range."
            )
        return out

    @staticmethod
    def _check_rim_range(rim_range) -> np.ndarray:
        if rim_range is None:
            return TABLE_HALF_EXTENT.copy()
        out = _positive_pair("rim_range", rim_range)
        if (out > TABLE_HALF_EXTENT + 1e-12).any():
            raise ValueError(
                f"rim_range={rim_range!r} puts the rims off the table; the table's half extents "
                f"are {tuple(TABLE_HALF_EXTENT.tolist())}."
            )
        return out

    @staticmethod
    def _check_hand_range(hand_range) -> np.ndarray:
        if hand_range is None:
            return HAND_RANGE.copy()
        out = _positive_pair("hand_range", hand_range)
        if out[0] < HAND_RANGE[0] - 1e-12 or (out > MAX_HAND_RANGE + 1e-12).any():
            raise ValueError(
                f"hand_range={hand_range!r} is outside what the arm can do: x must be in "
                f"{HAND_RANGE[0]:.2f}-{MAX_HAND_RANGE[0]:.2f} (the fixed start is at x 1.10, "
                f"{HAND_RANGE[0]:.2f} from the table centre) and y at most "
                f"{MAX_HAND_RANGE[1]:.2f} (the arm's reach at the push height)."
            )
        return out

    def _check_layouts_fit(self) -> None:
        """Sample a few layouts with a fixed seed: fail now, not at a later ``reset()``."""
        rng = np.random.default_rng(0)
        for _ in range(_FEASIBILITY_LAYOUTS):
            if self._sample_layout(rng) is None:
                raise ValueError(self._no_layout_message())

    # -- specs ----------------------------------------------------------------------------
    def _make_specs(self) -> None:
        n, (h, w) = self.n_objects, self.image_size
        k = self._keys
        obs = Composite(shape=())
        obs[k["observation"]] = Unbounded((self.sim.observation_dim,), dtype=torch.float32)
        obs[k["achieved_goal"]] = Unbounded((n, 2), dtype=torch.float32)
        obs[k["desired_goal"]] = Unbounded((n, 2), dtype=torch.float32)
        pos_key = k["objects_position"]
        position = Unbounded((n, 2), dtype=torch.float32)
        if isinstance(pos_key, tuple):
            # the parent of the positions is a per-object sub-tensordict of shape [N]
            obs[pos_key[:-1]] = Composite({pos_key[-1]: position}, shape=(n,))
        else:
            obs[pos_key] = position
        obs[k["object_distance"]] = Unbounded((n,), dtype=torch.float32)
        obs[k["is_success"]] = Categorical(2, shape=(1,), dtype=torch.bool)
        obs[k["step_count"]] = Bounded(
            0, torch.iinfo(torch.int64).max, shape=(1,), dtype=torch.int64
        )
        if self.control_labels:
            obs[k["control"]] = Categorical(2, shape=(n,), dtype=torch.bool)
            obs[k["contact"]] = Categorical(2, shape=(n,), dtype=torch.bool)
        if self.hand_where:
            obs[k["hand_where"]] = Bounded(-1.0, 1.0, shape=(2,), dtype=torch.float32)
        image = Bounded(0, 255, shape=(h, w, 3), dtype=torch.uint8)
        labels = Bounded(0, n + 1, shape=(h, w), dtype=torch.int64)
        if self.from_pixels:
            obs[k["pixels"]] = image.clone()
        if self.segmentation:
            obs[k["segmentation"]] = labels.clone()
        if self.goal_pixels:
            obs[k["goal_pixels"]] = image.clone()
            if self.segmentation:
                obs[k["goal_segmentation"]] = labels.clone()
        self.observation_spec = obs.to(self.device)
        self.action_spec = Bounded(
            -1.0, 1.0, shape=(self.sim.action_dim,), dtype=torch.float32, device=self.device
        )
        self.reward_spec = Unbounded((1,), dtype=torch.float32, device=self.device)
        self.done_spec = Composite(
            done=Categorical(2, shape=(1,), dtype=torch.bool),
            terminated=Categorical(2, shape=(1,), dtype=torch.bool),
            truncated=Categorical(2, shape=(1,), dtype=torch.bool),
            device=self.device,
        )

    # -- sampling -------------------------------------------------------------------------
    def _sample_xy(
        self,
        rng: np.random.Generator,
        *,
        avoid: np.ndarray | None = None,
        away_from: np.ndarray | None = None,
    ) -> np.ndarray | None:
        """N xy in the object area, uniform given the constraints, or ``None`` if none found.

        The pucks' centres are at least ``_MIN_SEPARATION`` apart, each at least
        ``_HAND_CLEARANCE`` from the point ``avoid`` and puck k at least ``min_goal_distance``
        from ``away_from[k]``. Rejection sampling, ``_SAMPLE_BATCH`` candidates at a time.
        """
        n = self.n_objects
        off_diagonal = ~np.eye(n, dtype=bool)
        for _ in range(_SAMPLE_TRIES // _SAMPLE_BATCH):
            xy = TABLE_CENTER + rng.uniform(-1.0, 1.0, (_SAMPLE_BATCH, n, 2)) * self.object_range
            dist = np.linalg.norm(xy[:, :, None] - xy[:, None], axis=-1)  # [M, N, N]
            ok = ((dist >= _MIN_SEPARATION) | ~off_diagonal).all(axis=(1, 2))
            if avoid is not None:
                ok &= (np.linalg.norm(xy - avoid, axis=-1) >= _HAND_CLEARANCE).all(axis=1)
            if away_from is not None:
                ok &= (np.linalg.norm(xy - away_from, axis=-1) >= self.min_goal_distance).all(
                    axis=1
                )
            hits = np.flatnonzero(ok)
            if hits.size:
                return xy[hits[0]]
        return None

    def sample_goals(self, n: int, seed: int) -> torch.Tensor:
        """``n`` goal layouts ``[n, n_objects, 2]`` from the env's goal distribution, seeded.

        Each layout is uniform over the object area with the pucks' centres at least
        ``_MIN_SEPARATION`` apart, drawn as the env draws its goals but independent of the
        current scene (the goals of resets also keep ``min_goal_distance`` from the starts). The
        env's own random state is not touched. HER-style replay can relabel with them ("env
        goals", as the SMORL release's SAC baseline does).

        Examples:
            >>> env = MultiObjectRearrangeEnv(n_objects=3)
            >>> goals = env.sample_goals(4, seed=0)
            >>> goals.shape, bool((goals == env.sample_goals(4, seed=0)).all())
            (torch.Size([4, 3, 2]), True)
            >>> env.close()
        """
        if not isinstance(n, int) or n < 1:
            raise ValueError(f"sample_goals: n must be a positive int, got {n!r}.")
        rng = np.random.default_rng(seed)
        goals = []
        for _ in range(n):
            xy = self._sample_xy(rng)
            if xy is None:
                raise RuntimeError(self._no_layout_message())
            goals.append(xy)
        return torch.as_tensor(np.stack(goals), dtype=torch.float32, device=self.device)

    def _sample_hand(self, rng: np.random.Generator) -> np.ndarray | None:
        """The gripper's start xy: fixed, or uniform in its box (clear of push's fixed starts)."""
        if self.hand_start == "fixed":
            return HAND_START_XY
        for _ in range(_SAMPLE_TRIES // _SAMPLE_BATCH):
            hand = rng.uniform(self.sim.hand_low[:2], self.sim.hand_high[:2])
            if self.mode == "rearrange":
                return hand
            starts = PUSH_STARTS[: self.n_objects]
            if (np.linalg.norm(starts - hand, axis=-1) >= _HAND_CLEARANCE).all():
                return hand
        return None

    def _sample_layout(
        self, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """``(starts, goals)`` [N, 2] each and the gripper's start xy, or ``None`` if the
        sampler found none."""
        for _ in range(4):  # a new set of starts if no goals fit around these
            hand = self._sample_hand(rng)
            if hand is None:
                return None
            if self.mode == "rearrange":
                start = self._sample_xy(rng, avoid=hand)
                if start is None:
                    continue
            else:
                start = PUSH_STARTS[: self.n_objects]
            goal = self._sample_xy(rng, away_from=start)
            if goal is not None:
                return start, goal, hand
        return None

    def _no_layout_message(self) -> str:
        hand = ""
        if self.mode == "rearrange":
            hand = f" and the starts >= {_HAND_CLEARANCE} m from the gripper"
        return (
            f"object_range={tuple(self.object_range.tolist())} is too small for "
            f"n_objects={self.n_objects} pucks in mode={self.mode!r}: no placement found of "
            f"{self.n_objects} non-overlapping pucks (centres >= {_MIN_SEPARATION:.2f} m apart) "
            f"with each goal >= min_goal_distance={self.min_goal_distance} m from its start"
            f"{hand}; enlarge object_range, or lower n_objects or min_goal_distance."
        )

    # -- rendering ------------------------------------------------------------------------
    def image_coordinates(self, points) -> torch.Tensor:
        """Where world points ``[..., 3]`` (metres) appear in this env's images.

        In the convention of :func:`~torchrl_oc.transforms.slot_where`: ``x`` from -1 (left
        border) to 1 (right), ``y`` from -1 (top) to 1 (bottom), for this env's ``camera``
        (orthographic ``"top"`` or ``"top_perspective"``), ``camera_zoom`` and
        ``image_size``, as float32 (computed in float64). Points outside the view fall outside
        ``[-1, 1]`` (not clamped). With it, a known point, such as the grip site the robot
        senses (``observation[..., :3]``), can be compared with slot positions
        (``hand_where=True`` writes it every step).

        Examples:
            >>> env = MultiObjectRearrangeEnv(2, hand_where=True)
            >>> td = env.reset()
            >>> grip = td["observation"][:3]  # the grip site the robot senses
            >>> torch.allclose(td["hand_where"], env.image_coordinates(grip), atol=1e-5)
            True
        """
        pts = torch.as_tensor(np.asarray(points, dtype=np.float64))
        if pts.shape[-1:] != (3,):
            raise ValueError(
                f"image_coordinates takes world points [..., 3] (x, y, z in metres), got shape "
                f"{tuple(pts.shape)}; the grip site is observation[..., :3]."
            )
        m, d = self.sim.model, self.sim.data
        cam = m.camera(self.camera).id
        rot = torch.as_tensor(d.cam_xmat[cam].reshape(3, 3))  # columns: camera x, y, z axes
        local = (pts - torch.as_tensor(d.cam_xpos[cam])) @ rot  # camera frame (looks along -z)
        h, w = self.image_size
        if m.cam_projection[cam] == mujoco.mjtProjection.mjPROJ_ORTHOGRAPHIC:
            half_h = torch.full_like(local[..., 2], m.cam_fovy[cam] / 2)  # metres
        else:
            half_h = -local[..., 2] * np.tan(np.deg2rad(m.cam_fovy[cam]) / 2)
        x = local[..., 0] / (half_h * w / h)
        y = -local[..., 1] / half_h
        return torch.stack([x, y], -1).to(torch.float32)

    def _get_renderer(self) -> SceneRenderer:
        if self._renderer is None:
            h, w = self.image_size
            try:
                self._renderer = SceneRenderer(
                    self.sim.model, h, w, camera=self.camera, geom_labels=self.sim.geom_labels
                )
                close_at_exit(self._renderer)
            except Exception as err:  # GL libraries raise many different error types
                raise RuntimeError(
                    f"Cannot create the MuJoCo offscreen renderer ({err!r}). Rendering needs a "
                    "headless GL backend: set MUJOCO_GL=egl (apt-get install -y libegl1 libgl1) "
                    "or MUJOCO_GL=osmesa (apt-get install -y libosmesa6) before importing mujoco."
                ) from err
        return self._renderer

    def _render(self, out: dict, *, rgb_key: str, seg_key: str, rgb: bool, seg: bool) -> None:
        image, labels = self._get_renderer().render(self.sim.data, rgb=rgb, segmentation=seg)
        if rgb:
            out[self._keys[rgb_key]] = torch.from_numpy(image).to(self.device)
        if seg:
            out[self._keys[seg_key]] = torch.from_numpy(labels).to(self.device)

    def _render_goal(self) -> None:
        self._goal_images = {}
        if not self.goal_pixels:
            return
        state = self.sim.get_state()
        try:
            self.sim.set_object_xy(self._goal)
            if self.goal_hide_arm:
                self.sim.hide_arm()
            self._render(
                self._goal_images,
                rgb_key="goal_pixels",
                seg_key="goal_segmentation",
                rgb=True,
                seg=self.segmentation,
            )
        finally:
            self.sim.set_state(state)

    # -- EnvBase API ----------------------------------------------------------------------
    def _observe(self) -> TensorDictBase:
        k, dev = self._keys, self.device
        sim = self.sim
        xy = sim.object_xy()
        dist = np.linalg.norm(xy - self._goal, axis=-1)
        success = bool((dist < self.distance_threshold).all())
        state = sim.observation()
        out = {
            k["observation"]: torch.as_tensor(state, dtype=torch.float32, device=dev),
            k["achieved_goal"]: torch.as_tensor(xy, dtype=torch.float32, device=dev),
            k["desired_goal"]: torch.as_tensor(self._goal, dtype=torch.float32, device=dev),
            k["object_distance"]: torch.as_tensor(dist, dtype=torch.float32, device=dev),
            k["is_success"]: torch.tensor([success], device=dev),
            k["step_count"]: torch.tensor([self._steps], dtype=torch.int64, device=dev),
        }
        if self.hand_where:
            out[k["hand_where"]] = self.image_coordinates(state[:3]).to(dev)  # grip site
        if self.from_pixels or self.segmentation:
            self._render(
                out,
                rgb_key="pixels",
                seg_key="segmentation",
                rgb=self.from_pixels,
                seg=self.segmentation,
            )
        for key, value in self._goal_images.items():
            out[key] = value.clone()
        td = TensorDict(batch_size=(), device=dev)
        for key, value in out.items():
            td.set(key, value)
        pos_key = k["objects_position"]
        if isinstance(pos_key, tuple):
            td.set(
                pos_key[:-1],
                TensorDict(
                    {pos_key[-1]: torch.as_tensor(xy, dtype=torch.float32, device=dev)},
                    batch_size=(self.n_objects,),
                    device=dev,
                ),
            )
        else:
            td.set(pos_key, torch.as_tensor(xy, dtype=torch.float32, device=dev))
        self._last_distance, self._last_success = dist, success
        return td

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        goal = None
        if self._truncated and self._chained + 1 < self.chain_episodes:
            # chain_episodes: go on from where the truncated episode left the scene
            goal = self._sample_xy(self._rng, away_from=self.sim.object_xy())
        if goal is not None:
            self._goal = goal
            self._chained += 1
        else:
            layout = self._sample_layout(self._rng)
            if layout is None:  # the construction check makes this very unlikely
                raise RuntimeError(self._no_layout_message())
            start, self._goal, hand = layout
            if self.sim.look is not None:
                self.sim.draw_look(self._look_rng)
            self.sim.n_substeps = 20  # the arm is driven to its start as with Fetch's period
            self.sim.reset(start, hand_xy=None if self.hand_start == "fixed" else hand)
            self.sim.n_substeps = self.n_substeps
            self._chained = 0
        self._truncated = False
        self._steps = 0
        self._needs_reset = False
        self._render_goal()
        td = self._observe()
        false = torch.zeros(1, dtype=torch.bool, device=self.device)
        if self.control_labels:
            no = torch.zeros(self.n_objects, dtype=torch.bool, device=self.device)
            td.set(self._keys["control"], no)
            td.set(self._keys["contact"], no.clone())
        td.set("done", false.clone())
        td.set("terminated", false.clone())
        td.set("truncated", false.clone())
        return td

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self._needs_reset:
            raise RuntimeError(
                "MultiObjectRearrangeEnv.step() was called before reset(); call env.reset() "
                "first (there is no goal yet)."
            )
        action = tensordict.get(self.action_key)
        if action.shape != (self.sim.action_dim,):
            raise ValueError(
                f"Expected an action of shape ({self.sim.action_dim},) in {self.action_key!r} "
                f"for action_mode={self.action_mode!r}, got {tuple(action.shape)}."
            )
        check_finite_action(action, self.action_key)
        action = action.detach().cpu().numpy()
        if self.control_labels:
            gate = self.control_gate_distance
            if gate is None or self.sim.gripper_object_distance().min() <= gate:
                spread = self.sim.counterfactual_spread(self.counterfactual_actions, action)
            else:
                self.sim.step(action)
                spread = np.zeros(self.n_objects)
        else:
            self.sim.step(action)
        self._steps += 1
        td = self._observe()
        if self.control_labels:
            dev = self.device
            td.set(self._keys["control"], torch.as_tensor(spread > self.control_tol, device=dev))
            contact = self.sim.gripper_object_contacts()
            td.set(self._keys["contact"], torch.as_tensor(contact, device=dev))
        dist, success = self._last_distance, self._last_success
        if self.reward_type == "sum":
            reward = -float(dist.sum())
        elif self.reward_type == "mean":
            reward = -float(dist.mean())
        else:
            reward = 0.0 if success else -1.0
        terminated = success and self.terminate_on_success
        truncated = self._steps >= self.max_episode_steps
        self._truncated = truncated and not terminated
        dev = self.device
        td.set("reward", torch.tensor([reward], dtype=torch.float32, device=dev))
        td.set("terminated", torch.tensor([terminated], device=dev))
        td.set("truncated", torch.tensor([truncated], device=dev))
        td.set("done", torch.tensor([terminated or truncated], device=dev))
        return td

    def _set_seed(self, seed: int | None) -> None:
        self._rng = np.random.default_rng(seed)
        # the textured look draws from its own stream: layouts stay those of scene="plain"
        self._look_rng = np.random.default_rng(None if seed is None else [int(seed), 1])
        self._truncated = False  # the next reset is a full one

    def close(self, *, raise_if_closed: bool = True) -> None:
        """Free the renderer's GL context, then close the env."""
        renderer = self.__dict__.get("_renderer")
        if renderer is not None:
            renderer.close()
            self._renderer = None
        super().close(raise_if_closed=raise_if_closed)


def make_multi_object_rearrange_env(n_objects: int = 2, **kwargs) -> MultiObjectRearrangeEnv:
    """Build a ready :class:`MultiObjectRearrangeEnv` (float32, step count, truncation built in).

    Args:
        n_objects: number of pucks, 1 to 4.
        **kwargs: keyword arguments of :class:`MultiObjectRearrangeEnv`.

    Returns:
        the environment.

    Examples:
        >>> env = make_multi_object_rearrange_env(n_objects=1, max_episode_steps=2)
        >>> td = env.rollout(5, break_when_any_done=True)
        >>> td.shape, td["next", "truncated"][-1].item(), td["next", "step_count"][-1].item()
        (torch.Size([2]), True, 2)
        >>> env.close()
    """
    return MultiObjectRearrangeEnv(n_objects, **kwargs)
