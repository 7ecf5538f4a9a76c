"""MuJoCo simulation and rendering of the MultiObjectRearrange scene (no TorchRL here).

The scene is the Fetch robot of gymnasium-robotics (``fetch/push.xml``, or
``fetch/pick_and_place.xml`` when the gripper fingers are actuated) with the original block
removed, ``n_objects`` distinctly coloured pucks (cylinders, radius 0.035 m, height 0.04 m) on
the table and two top-down cameras above the table centre: ``"top"`` (orthographic, sees a
0.74 m square: the whole table) and ``"top_perspective"`` (fovy 45 degrees). In the images the
robot is at the top, +x points down and +y to the right. The arm is driven through the
Fetch mocap weld exactly like gymnasium-robotics does (``mocap_set_action``: the mocap is reset
onto the gripper body, then displaced), 20 substeps of 0.002 s per control step.

:class:`RearrangeSim` holds the ``MjModel`` / ``MjData`` pair and the task geometry,
:class:`SceneRenderer` renders RGB and per-pixel entity ids of one camera from one scene update.
The TorchRL environment lives in :mod:`torchrl_oc.envs.multi_object_rearrange`.

Examples:
    >>> import numpy as np
    >>> from torchrl_oc.envs._rearrange_scene import RearrangeSim
    >>> sim = RearrangeSim(2)
    >>> sim.reset(np.array([[1.2, 0.6], [1.4, 0.9]]))
    >>> sim.object_pos().shape
    (2, 3)
    >>> sim.step(np.array([1.0, 0.0]))  # move the gripper along +x
    >>> sim.observation().shape == (sim.observation_dim,)
    True
"""

from __future__ import annotations

import gc
import os
from collections.abc import Sequence
from typing import Literal

import gymnasium_robotics
import mujoco
import numpy as np
from gymnasium_robotics.utils import mujoco_utils

from torchrl_oc.envs._rendering import gl_context_class

#: xy of the table centre and its half extents (the table top is at z = 0.4 m).
TABLE_CENTER = np.array([1.3, 0.75])
TABLE_HALF_EXTENT = np.array([0.25, 0.35])
TABLE_TOP_Z = 0.4
PUCK_RADIUS = 0.035
PUCK_HALF_HEIGHT = 0.02
#: How far (metres) a puck's side may sink into a rim before a step sets it back (contacts are
#: soft: a puck resting against a rim sinks ~1 mm).
RIM_TOLERANCE = 0.005
PUCK_MASS = 1.0
#: RGBA of the pucks' materials, in object order (red, green, blue, yellow). The lights of the
#: Fetch scene brighten a surface facing the camera about 1.5x: these render saturated.
PUCK_COLORS = np.array(
    [
        [0.60, 0.04, 0.04, 1.0],
        [0.05, 0.50, 0.08, 1.0],
        [0.05, 0.15, 0.65, 1.0],
        [0.62, 0.52, 0.02, 1.0],
    ]
)
MAX_OBJECTS = len(PUCK_COLORS)
#: xy where the gripper starts every episode: at the robot's edge of the table, where the arm
#: hides little of the table from the top camera.
HAND_START_XY = np.array([1.10, 0.75])
#: Height of the grip site in planar mode: the fingers then span z 0.41-0.46, the pucks' side.
HAND_PUSH_Z = 0.43
#: The gripper target is clipped to this box (x, y, z); planar mode holds z at HAND_PUSH_Z.
#: It is inset 5 cm from the table edges so that a puck pushed ahead of the gripper stays on
#: the table (the rims along the edges stop it there).
HAND_LOW = np.array([1.10, 0.45, 0.415])
HAND_HIGH = np.array([1.50, 1.05, 0.75])
#: Half extents (x, y) of that box around ``TABLE_CENTER``: the default ``hand_range``.
HAND_RANGE = (HAND_HIGH[:2] - HAND_LOW[:2]) / 2
#: The largest ``hand_range``: driven to the corners of a wider box at the push height, the
#: grip site reached x 1.01-1.58 and y 0.35-1.15. From (0.27, 0.37) on the gripper can get
#: behind a puck resting against any rim (the rims stop pucks only, not the robot).
MAX_HAND_RANGE = np.array([0.28, 0.40])
#: Side of the square seen by the orthographic camera ``"top"`` (metres), centred on
#: xy (1.28, 0.75): the table (x 1.05-1.55, y 0.4-1.1) and the robot's base at the top.
TOP_VIEW_EXTENT = 0.74
#: xy of the centre of the ``"top"`` view.
TOP_VIEW_CENTER = np.array([1.28, 0.75])
#: Fixed start positions of the pucks in ``mode="push"`` (the first ``n_objects`` are used).
PUSH_STARTS = np.array([[1.22, 0.60], [1.22, 0.90], [1.44, 0.60], [1.44, 0.90]])

_FETCH_INITIAL_QPOS = {"robot0:slide0": 0.405, "robot0:slide1": 0.48, "robot0:slide2": 0.0}
_FINGER_JOINTS = ("robot0:r_gripper_finger_joint", "robot0:l_gripper_finger_joint")
_ASSETS = os.path.join(os.path.dirname(gymnasium_robotics.__file__), "envs", "assets", "fetch")


# -- the textured look (scene="textured") ---------------------------------------------------
#: the scene looks of :class:`RearrangeSim` (``scene=``)
SCENES = ("plain", "textured")
#: textured look: materials per texture kind (checker, gradient, noise) for the floor and table
_LOOK_VARIANTS = 2
#: textured look: flat coloured patches on the table (clutter; background in the segmentation)
_LOOK_DECALS = 8
#: side of the generated textures, pixels
_TEX_SIZE = 64


def _random_colour(rng: np.random.Generator) -> np.ndarray:
    """An RGB colour in [0, 1]: a random hue, saturation 0.2-1, value 0.25-1."""
    h, s, v = rng.uniform(0, 1), rng.uniform(0.2, 1.0), rng.uniform(0.25, 1.0)
    k = (np.array([5.0, 3.0, 1.0]) + h * 6.0) % 6.0
    return v - v * s * np.clip(np.minimum(k, 4.0 - k), 0.0, 1.0)


def checker_texture(rng: np.random.Generator, size: int = _TEX_SIZE, cells: int | None = None):
    """``[size, size, 3]`` uint8: a checkerboard of two random colours (2-8 cells a side)."""
    cells = int(rng.choice([2, 4, 8])) if cells is None else cells
    a, b = _random_colour(rng), _random_colour(rng)
    i = np.arange(size) * cells // size
    mask = ((i[:, None] + i[None, :]) % 2).astype(bool)
    return (np.where(mask[..., None], a, b) * 255).astype(np.uint8)


def gradient_texture(rng: np.random.Generator, size: int = _TEX_SIZE):
    """``[size, size, 3]`` uint8: a linear gradient between two random colours, random direction."""
    a, b = _random_colour(rng), _random_colour(rng)
    angle = rng.uniform(0, 2 * np.pi)
    y, x = np.mgrid[0:size, 0:size] / (size - 1) - 0.5
    t = np.clip(0.5 + (x * np.cos(angle) + y * np.sin(angle)), 0.0, 1.0)[..., None]
    return ((a * (1 - t) + b * t) * 255).astype(np.uint8)


def noise_texture(rng: np.random.Generator, size: int = _TEX_SIZE):
    """``[size, size, 3]`` uint8: smooth multi-coloured blotches (random colours on a 4-8 grid,
    bilinearly interpolated) plus fine grain."""
    cells = int(rng.integers(4, 9))
    coarse = np.stack([_random_colour(rng) for _ in range(cells * cells)]).reshape(cells, cells, 3)
    pos = np.linspace(0, cells - 1, size)
    i0 = np.floor(pos).astype(int).clip(0, cells - 2)
    f = (pos - i0)[:, None]
    rows = coarse[i0] * (1 - f[..., None]) + coarse[i0 + 1] * f[..., None]  # [size, cells, 3]
    cols = rows[:, i0] * (1 - f.T[..., None]) + rows[:, i0 + 1] * f.T[..., None]
    grain = rng.normal(0.0, 0.06, (size, size, 1))
    return (np.clip(cols + grain, 0, 1) * 255).astype(np.uint8)


TEXTURES = {"checker": checker_texture, "gradient": gradient_texture, "noise": noise_texture}
"""The texture generators of the textured look (each ``f(rng) -> [64, 64, 3] uint8``)."""


def _add_texture(spec: mujoco.MjSpec, name: str, image: np.ndarray, **material) -> None:
    h, w, _ = image.shape
    spec.add_texture(name=name, type=mujoco.mjtTexture.mjTEXTURE_2D, width=w, height=h, nchannel=3)
    spec.texture(name).data = np.ascontiguousarray(image).tobytes()
    textures = [""] * len(mujoco.mjtTextureRole.__members__)
    textures[int(mujoco.mjtTextureRole.mjTEXROLE_RGB)] = name
    spec.add_material(name=name, textures=textures[: int(mujoco.mjtTextureRole.mjNTEXROLE)],
                      specular=0.0, shininess=0.0, reflectance=0.0, **material)  # fmt: skip


class TexturedLook:
    """The textured, cluttered look of the scene (``scene="textured"``): rendering only.

    At construction (from ``seed``) it adds to the spec, for the floor and for the table,
    ``_LOOK_VARIANTS`` materials of each texture kind of :data:`TEXTURES` (checker, gradient,
    noise), one two-colour checker material per puck (its own colour and a random second one:
    pucks of several colours), ``_LOOK_DECALS`` flat patches on the table (visual only: they
    collide with nothing and are background in the segmentation) and a second, coloured point
    light. :meth:`draw` then picks, per episode, the floor's and the table's material and tint,
    each puck's brightness, the patches' places, sizes, turns and colours, and both lights'
    directions, colours and strengths. Fetch keeps its own colours (unless ``robot_rgba``).

    None of this touches the physics: the added geoms have ``contype = conaffinity = 0``.
    """

    def __init__(self, seed: int = 0) -> None:
        self.seed = int(seed)

    def add_to_spec(self, spec: mujoco.MjSpec, n_objects: int) -> None:
        """Add the textures, materials, patches and the second light to ``spec``."""
        rng = np.random.default_rng(self.seed)
        for part in ("floor", "table"):
            for kind, make in TEXTURES.items():
                for v in range(_LOOK_VARIANTS):
                    # texuniform: texrepeat tiles per metre (a table tile is 0.25-0.5 m)
                    repeat = rng.uniform(2.0, 4.0)
                    _add_texture(spec, f"look_{part}_{kind}{v}", make(rng),
                                 texrepeat=[repeat, repeat], texuniform=True)  # fmt: skip
        for k in range(n_objects):
            image = checker_texture(rng, cells=2)
            second = _random_colour(rng)
            own = np.clip(PUCK_COLORS[k, :3] * 1.4, 0, 1)
            mask = (image == image[0, 0]).all(-1)
            image = (np.where(mask[..., None], own, second) * 255).astype(np.uint8)
            # one tile across the puck's face: four quarters in two colours
            repeat = 1.0 / (2 * PUCK_RADIUS)
            _add_texture(spec, f"look_puck{k}", image, texrepeat=[repeat, repeat], texuniform=True)
            spec.geom(f"object{k}").material = f"look_puck{k}"
        for i in range(_LOOK_DECALS):
            spec.worldbody.add_geom(
                name=f"look_decal{i}",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                pos=[TABLE_CENTER[0], TABLE_CENTER[1], TABLE_TOP_Z + 0.0005 * (i + 1)],
                size=[0.03, 0.02, 0.0005],
                contype=0,
                conaffinity=0,
                rgba=[0.5, 0.5, 0.5, 1.0],
            )
        spec.worldbody.add_light(
            name="look_light", type=mujoco.mjtLightType.mjLIGHT_SPOT, pos=[1.3, 0.75, 1.5],
            dir=[0, 0, -1], diffuse=[0.3, 0.3, 0.3], castshadow=False, cutoff=60.0,
        )  # fmt: skip

    def bind(self, model: mujoco.MjModel, n_objects: int) -> None:
        """Find the ids of what :meth:`add_to_spec` added, in the compiled ``model``."""
        name = lambda kind, n: mujoco.mj_name2id(model, kind, n)  # noqa: E731
        geom, mat, light = (
            mujoco.mjtObj.mjOBJ_GEOM,
            mujoco.mjtObj.mjOBJ_MATERIAL,
            mujoco.mjtObj.mjOBJ_LIGHT,
        )
        self._floor = name(geom, "floor0")
        self._table = int(model.body("table0").geomadr[0])
        self._mats = {
            part: np.array([name(mat, f"look_{part}_{kind}{v}") for kind in TEXTURES
                            for v in range(_LOOK_VARIANTS)])
            for part in ("floor", "table")
        }  # fmt: skip
        self._puck_mats = np.array([name(mat, f"look_puck{k}") for k in range(n_objects)])
        self._decals = np.array([name(geom, f"look_decal{i}") for i in range(_LOOK_DECALS)])
        self._lights = np.array([name(light, "light0"), name(light, "look_light")])

    def draw(self, model: mujoco.MjModel, rng: np.random.Generator) -> None:
        """Draw an episode's look from ``rng`` into ``model`` (run ``mj_forward`` after it)."""
        for part, geom in (("floor", self._floor), ("table", self._table)):
            mat = self._mats[part][rng.integers(len(self._mats[part]))]
            model.geom_matid[geom] = mat
            model.geom_rgba[geom] = [1.0, 1.0, 1.0, 1.0]
            model.mat_rgba[mat] = [*rng.uniform(0.6, 1.0, 3), 1.0]
        for mat in self._puck_mats:
            model.mat_rgba[mat] = [*np.full(3, rng.uniform(0.8, 1.0)), 1.0]
        n = len(self._decals)
        half = TABLE_HALF_EXTENT - 0.04
        xy = TABLE_CENTER + rng.uniform(-1, 1, (n, 2)) * half
        model.geom_pos[self._decals, :2] = xy
        model.geom_size[self._decals, :2] = rng.uniform(0.012, 0.045, (n, 2))
        yaw = rng.uniform(0, np.pi, n)
        model.geom_quat[self._decals] = np.stack(
            [np.cos(yaw / 2), np.zeros(n), np.zeros(n), np.sin(yaw / 2)], -1
        )
        model.geom_rgba[self._decals] = np.concatenate(
            [np.stack([_random_colour(rng) for _ in range(n)]), np.ones((n, 1))], -1
        )
        key, spot = self._lights
        tilt, turn = rng.uniform(0, 0.6), rng.uniform(0, 2 * np.pi)
        model.light_dir[key] = [
            np.sin(tilt) * np.cos(turn),
            np.sin(tilt) * np.sin(turn),
            -np.cos(tilt),
        ]
        model.light_diffuse[key] = rng.uniform(0.4, 0.9) * rng.uniform(0.8, 1.0, 3)
        model.light_ambient[key] = np.full(3, rng.uniform(0.05, 0.35))
        model.light_pos[spot] = [*(TABLE_CENTER + rng.uniform(-0.4, 0.4, 2)), rng.uniform(0.9, 1.6)]
        model.light_diffuse[spot] = rng.uniform(0.0, 0.6) * rng.uniform(0.5, 1.0, 3)
        aim = np.array([*(TABLE_CENTER + rng.uniform(-0.2, 0.2, 2)), TABLE_TOP_Z])
        d = aim - model.light_pos[spot]
        model.light_dir[spot] = d / np.linalg.norm(d)


def build_rearrange_spec(
    n_objects: int,
    *,
    actuated_fingers: bool = False,
    offscreen_size: int = 64,
    rim_range: Sequence[float] | None = None,
    look: TexturedLook | None = None,
) -> mujoco.MjSpec:
    """Build the ``MjSpec`` of the scene: Fetch, table, ``n_objects`` pucks, camera ``"top"``.

    Args:
        n_objects: number of pucks, 1 to 4.
        actuated_fingers: start from ``pick_and_place.xml`` (two position actuators on the
            fingers) instead of ``push.xml`` (passive fingers).
        offscreen_size: minimum offscreen framebuffer width and height in pixels.
        rim_range: half extents (x, y) in metres of the rectangle, centred on the table, whose
            edges carry the puck-only rims; ``None``: the table's edges.
        look: a :class:`TexturedLook` to add (textures, clutter, a second light); ``None``:
            the plain scene.

    Returns:
        the uncompiled spec; ``spec.compile()`` gives the ``MjModel``.
    """
    if not 1 <= n_objects <= MAX_OBJECTS:
        raise ValueError(f"n_objects must be in 1..{MAX_OBJECTS}, got {n_objects}.")
    xml = "pick_and_place.xml" if actuated_fingers else "push.xml"
    spec = mujoco.MjSpec.from_file(os.path.join(_ASSETS, xml))
    spec.delete(spec.body("object0"))
    spec.delete(spec.site("target0"))
    # the mocap's green cross-hair geoms would show in the top view: remove them
    for geom in list(spec.body("robot0:mocap").geoms):
        spec.delete(geom)
    # Collision groups (contype / conaffinity bits): pucks (2 / 2|4) touch each other, the robot
    # (1 / 1|2) and the puck-only table surface (4 / 0): an analytic plane at the table top
    # plus four low rims along the table edges that keep the pucks on the table (invisible,
    # group 3). Pucks skip the table box and the floor: cylinder-plane contacts are ~2x cheaper
    # to simulate than cylinder-box ones.
    for geom in spec.geoms:
        if geom.parent.name.startswith("robot0:"):
            geom.conaffinity = 1 | 2
    (cx, cy), (hx, hy) = TABLE_CENTER, TABLE_HALF_EXTENT
    spec.worldbody.add_geom(
        name="puck_table_top",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        pos=[cx, cy, TABLE_TOP_Z],
        size=[hx, hy, 1.0],
        contype=4,
        conaffinity=0,
        group=3,
    )
    if rim_range is not None:
        hx, hy = (float(v) for v in rim_range)
    rim_half_height, t = 0.03, 0.02  # rim half height and half thickness
    for name, pos, size in (
        ("rim_x_low", [cx - hx - t, cy, 0.0], [t, hy + 2 * t, rim_half_height]),
        ("rim_x_high", [cx + hx + t, cy, 0.0], [t, hy + 2 * t, rim_half_height]),
        ("rim_y_low", [cx, cy - hy - t, 0.0], [hx + 2 * t, t, rim_half_height]),
        ("rim_y_high", [cx, cy + hy + t, 0.0], [hx + 2 * t, t, rim_half_height]),
    ):
        pos[2] = TABLE_TOP_Z + rim_half_height
        spec.worldbody.add_geom(
            name=name,
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=pos,
            size=size,
            contype=4,
            conaffinity=0,
            group=3,
        )
    for k in range(n_objects):
        # parked beside the table (resting on the puck-only plane) until a reset places them
        body = spec.worldbody.add_body(
            name=f"object{k}", pos=[2.0, 0.3 + 0.2 * k, TABLE_TOP_Z + PUCK_HALF_HEIGHT]
        )
        body.add_freejoint(name=f"object{k}:joint")
        # matte (no specular highlight) so that the colours stay distinct from above
        spec.add_material(
            name=f"object{k}_mat", rgba=PUCK_COLORS[k].tolist(), specular=0.0, shininess=0.0
        )
        body.add_geom(
            name=f"object{k}",
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[PUCK_RADIUS, PUCK_HALF_HEIGHT, 0.0],
            material=f"object{k}_mat",
            mass=PUCK_MASS,
            condim=3,
            contype=2,
            conaffinity=2 | 4,
        )
    # orthographic top view: pixel position is linear in table xy and the arm, which is
    # closer to the camera than the pucks, is not magnified (less occlusion)
    top = spec.worldbody.add_camera(
        name="top",
        pos=[TOP_VIEW_CENTER[0], TOP_VIEW_CENTER[1], 1.3],
        quat=[0.7071, 0.0, 0.0, 0.7071],
        fovy=TOP_VIEW_EXTENT,
    )
    top.proj = mujoco.mjtProjection.mjPROJ_ORTHOGRAPHIC
    spec.worldbody.add_camera(
        name="top_perspective",
        pos=[1.3, 0.75, 1.3],
        quat=[0.7071, 0.0, 0.0, 0.7071],
        fovy=45.0,
    )
    if look is not None:
        look.add_to_spec(spec, n_objects)
    spec.visual.global_.offwidth = max(offscreen_size, 64)
    spec.visual.global_.offheight = max(offscreen_size, 64)
    # no multisampling: 2x faster on software GL, and segmentation ids are not blended
    spec.visual.quality.offsamples = 0
    return spec


def check_rgba(rgba: Sequence[float], name: str = "robot_rgba") -> np.ndarray:
    """``rgba`` as a float array of 4 values in [0, 1], or a ``ValueError`` naming ``name``."""
    try:
        out = np.asarray(rgba, dtype=np.float64)
    except (TypeError, ValueError):
        out = np.empty(0)
    if out.shape != (4,) or not np.isfinite(out).all() or (out < 0).any() or (out > 1).any():
        raise ValueError(
            f"{name} must be 4 floats (red, green, blue, alpha) in [0, 1], got {rgba!r}."
        )
    return out


class RearrangeSim:
    """The MultiObjectRearrange simulation: Fetch arm on mocap, ``n_objects`` pucks.

    Args:
        n_objects: number of pucks, 1 to 4.
        action_mode: ``"xy"`` (2-d planar gripper displacement in [-1, 1], gripper held at
            puck height, fingers closed) or ``"full"`` (the 4-d Fetch action: xyz displacement
            and finger opening, fingers actuated).
        action_scale: metres of gripper displacement per unit action (Fetch: 0.05).
        n_substeps: MuJoCo steps of 0.002 s per control step (Fetch: 20).
        offscreen_size: minimum offscreen framebuffer size for rendering.
        hand_range: half extents (x, y) in metres of the box around the table centre that
            the gripper target is clipped to; ``None``: ``HAND_RANGE`` (0.20, 0.30), 5 cm
            inside the table edges. Checked by :class:`MultiObjectRearrangeEnv`.
        rim_range: half extents (x, y) in metres of the rectangle whose edges carry the
            puck-only rims; ``None``: ``TABLE_HALF_EXTENT``, the table's edges.
        scene: ``"plain"`` (the white table, one-coloured pucks) or ``"textured"``
            (:class:`TexturedLook`: textures, clutter, random light; :meth:`draw_look` draws an
            episode's look). Rendering only: the physics is the same.
        scene_seed: seed of the textured look's textures and second colours (``"textured"``).

    The observation vector (:meth:`observation`, length ``10 + 6 * n_objects``) is laid out as
    :func:`observation_slices` describes: gripper position (3), gripper linear velocity * dt
    (3), finger joint positions (2), finger joint velocities * dt (2), then the xyz positions of
    all pucks (3 each), then their linear velocities * dt (3 each). Velocities are scaled by the
    control period dt like in Fetch.

    Examples:
        >>> import numpy as np
        >>> sim = RearrangeSim(1)
        >>> sim.reset(np.array([[1.3, 0.75]]))
        >>> before = sim.grip_pos()
        >>> for _ in range(3):
        ...     sim.step(np.array([0.0, 1.0]))  # +y, 5 cm per step at most
        >>> bool(0.08 < sim.grip_pos()[1] - before[1] < 0.16)
        True
        >>> sim.observation()[observation_slices(1)["object0_pos"]].round(2).tolist()
        [1.3, 0.75, 0.42]
    """

    def __init__(
        self,
        n_objects: int,
        *,
        action_mode: Literal["xy", "full"] = "xy",
        action_scale: float = 0.05,
        n_substeps: int = 20,
        offscreen_size: int = 64,
        hand_range: Sequence[float] | None = None,
        rim_range: Sequence[float] | None = None,
        scene: Literal["plain", "textured"] = "plain",
        scene_seed: int = 0,
    ) -> None:
        if action_mode not in ("xy", "full"):
            raise ValueError(f"action_mode must be 'xy' or 'full', got {action_mode!r}.")
        self.n_objects = n_objects
        self.action_mode = action_mode
        self.action_scale = float(action_scale)
        half = HAND_RANGE if hand_range is None else np.asarray(hand_range, dtype=np.float64)
        #: the box the gripper target is clipped to (x, y, z)
        self.hand_low = np.array([*(TABLE_CENTER - half), HAND_LOW[2]])
        self.hand_high = np.array([*(TABLE_CENTER + half), HAND_HIGH[2]])
        self.n_substeps = int(n_substeps)
        #: half extents (x, y) of the rectangle whose edges carry the puck-only rims
        self.rim_range = TABLE_HALF_EXTENT.copy() if rim_range is None else np.asarray(rim_range)
        #: set pucks squeezed into a rim back against it after each step (see
        #: ``_keep_pucks_inside_rims``; off only to measure what it prevents)
        self.keep_pucks_inside_rims = True
        #: how many times a step has set a puck back since construction
        self.rim_corrections = 0
        if scene not in SCENES:
            raise ValueError(f"scene must be one of {SCENES}, got {scene!r}.")
        self.scene = scene
        #: the textured look (``scene="textured"``), else ``None``
        self.look = TexturedLook(scene_seed) if scene == "textured" else None
        self.model = build_rearrange_spec(
            n_objects,
            actuated_fingers=action_mode == "full",
            offscreen_size=offscreen_size,
            rim_range=self.rim_range,
            look=self.look,
        ).compile()
        if self.look is not None:
            self.look.bind(self.model, n_objects)
        self.data = mujoco.MjData(self.model)
        self.dt = self.n_substeps * self.model.opt.timestep
        m = self.model
        self._grip_site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "robot0:grip")
        self._gripper_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "robot0:gripper_link")
        self._object_bodies = np.array(
            [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"object{k}") for k in range(n_objects)]
        )
        joints = [m.joint(f"object{k}:joint") for k in range(n_objects)]
        self._object_qpos = np.array([m.jnt_qposadr[j.id] for j in joints])
        self._object_dof = np.array([m.jnt_dofadr[j.id] for j in joints])
        fingers = [m.joint(name).id for name in _FINGER_JOINTS]
        self._finger_qpos = np.array([m.jnt_qposadr[j] for j in fingers])
        self._finger_dof = np.array([m.jnt_dofadr[j] for j in fingers])
        self._base_slide_qpos = m.jnt_qposadr[m.joint("robot0:slide0").id]
        self._jac = np.zeros((3, m.nv))
        self._saved: mujoco.MjData | None = None
        self.geom_labels = self._make_geom_labels()
        self._setup_arm()
        self._initial_state = self.get_state()

    @property
    def observation_dim(self) -> int:
        """Length of :meth:`observation`."""
        return 10 + 6 * self.n_objects

    @property
    def action_dim(self) -> int:
        """2 for ``action_mode="xy"``, 4 for ``"full"``."""
        return 2 if self.action_mode == "xy" else 4

    def _make_geom_labels(self) -> np.ndarray:
        """Entity id per geom: 0 background, k + 1 for puck k, n_objects + 1 for the robot."""
        m = self.model
        labels = np.zeros(m.ngeom, dtype=np.int64)
        for g in range(m.ngeom):
            body = m.body(m.geom_bodyid[g]).name
            if body.startswith("robot0:"):
                labels[g] = self.n_objects + 1
        for k in range(self.n_objects):
            labels[m.geom(f"object{k}").id] = k + 1
        return labels

    def _setup_arm(self) -> None:
        """Fetch's ``_env_setup``, then lower the gripper to its start pose."""
        m, d = self.model, self.data
        for name, value in _FETCH_INITIAL_QPOS.items():
            mujoco_utils.set_joint_qpos(m, d, name, value)
        mujoco_utils.reset_mocap_welds(m, d)
        mujoco.mj_forward(m, d)
        d.mocap_quat[0] = [1.0, 0.0, 1.0, 0.0]
        self._drive_gripper_to(HAND_START_XY)
        d.time = 0.0
        mujoco.mj_forward(m, d)

    def _drive_gripper_to(self, xy: np.ndarray) -> None:
        """Pull the grip site to ``xy`` at the push height through the mocap weld, then rest."""
        m, d = self.model, self.data
        target = np.array([xy[0], xy[1], HAND_PUSH_Z])
        for _ in range(15):
            d.mocap_pos[0] = d.xpos[self._gripper_body] + (target - self.grip_pos())
            mujoco.mj_step(m, d, nstep=self.n_substeps)
        d.qvel[:] = 0.0

    def paint_robot(self, rgba: Sequence[float]) -> None:
        """Render every robot geom in one matte colour ``rgba`` (4 floats in [0, 1]).

        Fetch's arm is drawn in several greys, white and blue; one colour makes it one
        colour-uniform region for slot encoders. The materials the robot uses (and no other
        geom does) get ``rgba``, no texture and no specular highlight. Physics is unchanged.
        """
        rgba = check_rgba(rgba)
        m = self.model
        robot = self.geom_labels == self.n_objects + 1
        robot_mats = set(m.geom_matid[robot].tolist()) - {-1}
        other_mats = set(m.geom_matid[~robot].tolist())
        if robot_mats & other_mats:
            raise RuntimeError(f"materials {robot_mats & other_mats} are shared with the scene.")
        m.geom_rgba[robot] = rgba
        for mat in robot_mats:
            m.mat_rgba[mat] = rgba
            m.mat_texid[mat] = -1
            m.mat_specular[mat] = 0.0
            m.mat_shininess[mat] = 0.0
            m.mat_reflectance[mat] = 0.0

    def draw_look(self, rng: np.random.Generator) -> None:
        """Draw a new textured look from ``rng`` (``scene="textured"``; see :class:`TexturedLook`).

        Changes only what is rendered; call it before :meth:`reset` (which recomputes the
        kinematics the renderer reads).
        """
        if self.look is None:
            raise RuntimeError("draw_look() needs scene='textured'.")
        self.look.draw(self.model, rng)

    # -- state ----------------------------------------------------------------------------
    def get_state(self) -> np.ndarray:
        """The full integration state (``mjSTATE_INTEGRATION``, mocap included)."""
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        state = np.empty(mujoco.mj_stateSize(self.model, spec))
        mujoco.mj_getState(self.model, self.data, state, spec)
        return state

    def set_state(self, state: np.ndarray) -> None:
        """Restore a state from :meth:`get_state` and recompute the kinematics."""
        mujoco.mj_setState(self.model, self.data, state, mujoco.mjtState.mjSTATE_INTEGRATION)
        mujoco.mj_forward(self.model, self.data)

    def reset(self, object_xy: np.ndarray, hand_xy: np.ndarray | None = None) -> None:
        """Restore the start pose of the arm and put the pucks at ``object_xy`` ([N, 2]), at rest.

        With ``hand_xy`` the gripper is then moved to that xy (at the push height) with the
        pucks parked off the table, so that the arm's way there does not push them.
        """
        mujoco.mj_resetData(self.model, self.data)
        mujoco.mj_setState(
            self.model, self.data, self._initial_state, mujoco.mjtState.mjSTATE_INTEGRATION
        )
        if hand_xy is not None:
            parked = np.stack([np.full(self.n_objects, 3.0), np.arange(self.n_objects)], -1)
            self.set_object_xy(parked)
            self._drive_gripper_to(np.asarray(hand_xy, dtype=np.float64))
            self.data.time = 0.0
        self.set_object_xy(object_xy)

    def set_object_xy(self, object_xy: np.ndarray) -> None:
        """Teleport the pucks upright to ``object_xy`` ([N, 2]) on the table, at rest."""
        d = self.data
        object_xy = np.asarray(object_xy, dtype=np.float64).reshape(self.n_objects, 2)
        for k in range(self.n_objects):
            a = self._object_qpos[k]
            d.qpos[a : a + 2] = object_xy[k]
            d.qpos[a + 2] = TABLE_TOP_Z + PUCK_HALF_HEIGHT
            d.qpos[a + 3 : a + 7] = [1.0, 0.0, 0.0, 0.0]
            v = self._object_dof[k]
            d.qvel[v : v + 6] = 0.0
        mujoco.mj_forward(self.model, d)

    # -- dynamics -------------------------------------------------------------------------
    def step(self, action: np.ndarray) -> None:
        """Apply one control step: move the mocap target by the scaled action, simulate."""
        m, d = self.model, self.data
        action = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        grip = self.grip_pos()
        target = grip.copy()
        if self.action_mode == "xy":
            target[:2] += action[:2] * self.action_scale
            target[2] = HAND_PUSH_Z
        else:
            target += action[:3] * self.action_scale
            # gymnasium-robotics: both fingers get the same position control
            d.ctrl[:] = d.qpos[self._finger_qpos] + action[3]
        target = np.clip(target, self.hand_low, self.hand_high)
        # mujoco_utils.mocap_set_action: mocap reset onto the welded body, then displaced
        d.mocap_pos[0] = d.xpos[self._gripper_body] + (target - grip)
        d.mocap_quat[0] = [1.0, 0.0, 1.0, 0.0]
        mujoco.mj_step(m, d, nstep=self.n_substeps)
        if self.keep_pucks_inside_rims:
            self.rim_corrections += self._keep_pucks_inside_rims()
        if self.action_mode == "xy":
            # fingers blocked closed, like FetchPush's block_gripper
            d.qpos[self._finger_qpos] = 0.0
        # positions and contacts of the new state (mj_step leaves them one substep behind), so
        # that readings, and a state restored with set_state, match the integrated state
        mujoco.mj_forward(m, d)

    def _keep_pucks_inside_rims(self) -> int:
        """Put a puck the arm has squeezed into a rim back against it, its outward motion stopped.

        The rims stop pucks only, and the mocap-driven arm pushes with any force: a puck caught
        between the gripper and a rim was pressed through it and slid off the table, out of reach
        for the rest of the episode: in 1.3-2.3 % of the steps of saturated random actions
        with ``rim_range`` at the gripper box's edges, 0.1 % with the default workspace
        (``benchmarks/results/multi_object_rearrange_rims.json``). As
        martius-lab/SMORL's Sawyer envs clamp their pucks' positions, a puck whose centre lies
        more than ``RIM_TOLERANCE`` inside a rim is set back to touch it. Returns how many
        pucks were set back.
        """
        d = self.data
        xy_at = self._object_qpos[:, None] + np.arange(2)  # [N, 2] qpos indices of x, y
        v_at = self._object_dof[:, None] + np.arange(2)  # linear velocity x, y
        rel = d.qpos[xy_at] - TABLE_CENTER
        limit = self.rim_range - PUCK_RADIUS
        out = np.abs(rel) > limit + RIM_TOLERANCE
        if not out.any():
            return 0
        side = np.sign(rel)
        d.qpos[xy_at] = np.where(out, TABLE_CENTER + side * limit, d.qpos[xy_at])
        d.qvel[v_at] = np.where(out & (np.sign(d.qvel[v_at]) == side), 0.0, d.qvel[v_at])
        return int(out.any(-1).sum())

    def counterfactual_spread(self, actions: np.ndarray, real_action: np.ndarray) -> np.ndarray:
        """Take the real step; return how far apart each puck's next xy could be, [N].

        Steps a copy of the state with each of ``actions`` ([K, action_dim]), restores it
        (the whole ``MjData``, bit-exact), then steps with ``real_action``. The result is the
        largest distance between the pucks' next xy over the K + 1 outcomes: 0 for a puck no
        action can affect.
        """
        m, d = self.model, self.data
        if self._saved is None:
            self._saved = mujoco.MjData(m)
        mujoco.mj_copyData(self._saved, m, d)
        outcomes = []
        for action in actions:
            self.step(action)
            outcomes.append(self.object_xy())
            mujoco.mj_copyData(d, m, self._saved)
        self.step(real_action)
        outcomes.append(self.object_xy())
        xy = np.stack(outcomes, axis=1)  # [N, K + 1, 2]
        return np.linalg.norm(xy[:, :, None] - xy[:, None], axis=-1).max(axis=(1, 2))

    def gripper_object_contacts(self) -> np.ndarray:
        """Whether each puck touches a robot geom in the current state, [N] bool."""
        d = self.data
        out = np.zeros(self.n_objects, dtype=bool)
        ncon = d.ncon
        if ncon:
            l1 = self.geom_labels[d.contact.geom1[:ncon]]
            l2 = self.geom_labels[d.contact.geom2[:ncon]]
            robot = self.n_objects + 1
            for a, b in ((l1, l2), (l2, l1)):
                hit = a[(b == robot) & (a >= 1) & (a <= self.n_objects)]
                out[hit - 1] = True
        return out

    def gripper_object_distance(self) -> np.ndarray:
        """Distance from the grip site to each puck's centre, [N]."""
        return np.linalg.norm(self.object_pos() - self.grip_pos(), axis=-1)

    # -- readings -------------------------------------------------------------------------
    def grip_pos(self) -> np.ndarray:
        """World position of the grip site (between the fingers), [3]."""
        return self.data.site_xpos[self._grip_site].copy()

    def object_pos(self) -> np.ndarray:
        """World positions of the pucks' centres, [N, 3]."""
        return self.data.xpos[self._object_bodies].copy()

    def object_xy(self) -> np.ndarray:
        """xy of the pucks, [N, 2]."""
        return self.data.xpos[self._object_bodies, :2].copy()

    def observation(self) -> np.ndarray:
        """The flat state vector (layout in the class docstring), float64."""
        m, d = self.model, self.data
        mujoco.mj_jacSite(m, d, self._jac, None, self._grip_site)
        grip_velp = self._jac @ d.qvel * self.dt
        obj_vel = np.stack([d.qvel[v : v + 3] for v in self._object_dof]) * self.dt
        return np.concatenate(
            [
                d.site_xpos[self._grip_site],
                grip_velp,
                d.qpos[self._finger_qpos],
                d.qvel[self._finger_dof] * self.dt,
                self.object_pos().ravel(),
                obj_vel.ravel(),
            ]
        )

    def hide_arm(self) -> None:
        """Slide the robot base 2 m back (kinematics only) so the camera does not see it.

        Only for rendering: restore the state with :meth:`set_state` afterwards.
        """
        self.data.qpos[self._base_slide_qpos] -= 2.0
        mujoco.mj_kinematics(self.model, self.data)


def observation_slices(n_objects: int) -> dict[str, slice]:
    """Name -> slice of the observation vector of :class:`RearrangeSim` with ``n_objects`` pucks.

    Keys: ``"gripper_pos"``, ``"gripper_velp"``, ``"gripper_state"``, ``"gripper_vel"``,
    ``"object{k}_pos"`` and ``"object{k}_velp"`` for each puck k, ``"objects_pos"`` and
    ``"objects_velp"`` (all pucks).
    """
    out = {
        "gripper_pos": slice(0, 3),
        "gripper_velp": slice(3, 6),
        "gripper_state": slice(6, 8),
        "gripper_vel": slice(8, 10),
    }
    pos0, vel0 = 10, 10 + 3 * n_objects
    for k in range(n_objects):
        out[f"object{k}_pos"] = slice(pos0 + 3 * k, pos0 + 3 * k + 3)
    for k in range(n_objects):
        out[f"object{k}_velp"] = slice(vel0 + 3 * k, vel0 + 3 * k + 3)
    out["objects_pos"] = slice(pos0, vel0)
    out["objects_velp"] = slice(vel0, vel0 + 3 * n_objects)
    return out


class SceneRenderer:
    """Offscreen renderer of one fixed camera: RGB and per-pixel entity ids, one scene update.

    Args:
        model: the compiled model (its offscreen buffer must be at least ``height x width``).
        height: image height in pixels.
        width: image width in pixels.
        camera: name of the fixed camera.
        geom_labels: int64 [ngeom] label of each geom (segmentation output); 0 for
            non-geom pixels and the background.

    Call :meth:`close` when done (it frees the GL context).

    Examples:
        >>> import numpy as np
        >>> sim = RearrangeSim(2)
        >>> sim.reset(np.array([[1.2, 0.6], [1.4, 0.9]]))
        >>> renderer = SceneRenderer(sim.model, 64, 64, geom_labels=sim.geom_labels)
        >>> rgb, ids = renderer.render(sim.data, segmentation=True)
        >>> rgb.shape, rgb.dtype, ids.shape, sorted(np.unique(ids).tolist())
        ((64, 64, 3), dtype('uint8'), (64, 64), [0, 1, 2, 3])
        >>> renderer.close()
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        height: int,
        width: int,
        camera: str = "top",
        geom_labels: np.ndarray | None = None,
    ) -> None:
        self._model = model
        self.height, self.width = int(height), int(width)
        if self.width > model.vis.global_.offwidth or self.height > model.vis.global_.offheight:
            raise ValueError(
                f"Image size {self.height}x{self.width} exceeds the model's offscreen buffer "
                f"{model.vis.global_.offheight}x{model.vis.global_.offwidth}; build the model "
                "with a larger offscreen_size."
            )
        # Renderers that are garbage but not yet collected (gymnasium's, in reference cycles)
        # free their MjrContext by id in whatever GL context is current: collected while this
        # one is current, they would delete its framebuffer (black frames). Collect them first.
        gc.collect()
        self._gl = gl_context_class()(self.width, self.height)
        self._gl.make_current()
        self._con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        self._scene = mujoco.MjvScene(model, maxgeom=10_000)
        self._option = mujoco.MjvOption()
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._camera.fixedcamid = model.camera(camera).id
        self._rect = mujoco.MjrRect(0, 0, self.width, self.height)
        self._buf = np.empty((self.height, self.width, 3), dtype=np.uint8)
        if geom_labels is None:
            geom_labels = np.arange(model.ngeom, dtype=np.int64) + 1
        self._geom_labels = np.asarray(geom_labels, dtype=np.int64)

    def render(
        self, data: mujoco.MjData, *, rgb: bool = True, segmentation: bool = False
    ) -> tuple[np.ndarray | None, np.ndarray | None]:
        """Render ``data`` from the camera.

        Returns:
            ``(rgb [H, W, 3] uint8 or None, labels [H, W] int64 or None)``.
        """
        if self._con is None:
            raise RuntimeError("SceneRenderer.render() called after close().")
        self._gl.make_current()
        scn = self._scene
        mujoco.mjv_updateScene(
            self._model,
            data,
            self._option,
            None,
            self._camera,
            mujoco.mjtCatBit.mjCAT_ALL,
            scn,
        )
        image = labels = None
        if rgb:
            mujoco.mjr_render(self._rect, scn, self._con)
            mujoco.mjr_readPixels(self._buf, None, self._rect, self._con)
            image = np.flipud(self._buf).copy()
        if segmentation:
            scn.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = 1
            scn.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = 1
            try:
                mujoco.mjr_render(self._rect, scn, self._con)
                mujoco.mjr_readPixels(self._buf, None, self._rect, self._con)
            finally:
                scn.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = 0
                scn.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = 0
            # segment id + 1 is encoded in the colour; 0 is the background
            buf = self._buf.astype(np.int64)
            segid = np.flipud(buf[..., 0] + (buf[..., 1] << 8) + (buf[..., 2] << 16))
            lut = np.zeros(scn.ngeom + 2, dtype=np.int64)
            geom_type = int(mujoco.mjtObj.mjOBJ_GEOM)
            for g in scn.geoms[: scn.ngeom]:
                if g.objtype == geom_type and 0 <= g.segid < scn.ngeom + 1:
                    lut[g.segid + 1] = self._geom_labels[g.objid]
            labels = lut[np.clip(segid, 0, scn.ngeom + 1)]
        return image, labels

    def close(self) -> None:
        """Free the GL resources (idempotent).

        ``mjr_freeContext`` deletes its framebuffers and textures by id in whatever GL context
        is current: freed while another renderer's context is current, it would delete that
        renderer's objects (same ids) and leave it rendering black frames. So this makes its
        own context current first.
        """
        if self._con is not None:
            if self._gl is not None:
                self._gl.make_current()
            self._con.free()
            self._con = None
        if self._gl is not None:
            self._gl.free()
            self._gl = None

    def __del__(self) -> None:
        # a renderer dropped without close() is freed here, in its own context (see close)
        try:
            self.close()
        except Exception:  # at interpreter exit the GL modules may be gone already
            pass
