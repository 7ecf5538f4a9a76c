"""Headless MuJoCo rendering: check the GL backend and fail clearly when it cannot work.

MuJoCo picks its GL backend from ``MUJOCO_GL`` once, when it is first imported;
``import torchrl_oc`` defaults it to ``egl`` before that happens. :func:`check_gl_backend` turns
the obscure failures of a missing backend into an error that says what to install.
"""

from __future__ import annotations

import importlib
import os

_VALID_BACKENDS = ("egl", "osmesa", "glfw")

_INSTALL_HINTS = {
    "egl": "apt-get install -y libegl1 libegl-mesa0 libgl1-mesa-dri (or set MUJOCO_GL=osmesa "
    "after apt-get install -y libosmesa6)",
    "osmesa": "apt-get install -y libosmesa6",
    "glfw": "a display (DISPLAY) is needed; on a headless machine set MUJOCO_GL=egl",
}


def gl_context_class():
    """The ``GLContext`` class of the backend named by ``MUJOCO_GL`` now.

    ``mujoco.GLContext`` is fixed when mujoco is first imported; if mujoco was imported before
    ``MUJOCO_GL`` was set, the backend module is imported here instead.
    """
    import mujoco

    backend = os.environ.get("MUJOCO_GL", "").lower()
    if backend in ("egl", "osmesa"):
        return importlib.import_module(f"mujoco.{backend}").GLContext
    return mujoco.GLContext


def check_gl_backend() -> None:
    """Raise a clear error if offscreen rendering cannot work in this process.

    Raises:
        RuntimeError: when ``MUJOCO_GL`` names an unknown backend or its GL context cannot be
            created, with the command that fixes it.

    Examples:
        >>> import torchrl_oc
        >>> from torchrl_oc.envs._rendering import check_gl_backend
        >>> check_gl_backend()  # silent where EGL works
    """
    backend = os.environ.get("MUJOCO_GL", "").lower()
    if backend not in _VALID_BACKENDS:
        raise RuntimeError(
            f"MUJOCO_GL={backend!r} is not a MuJoCo GL backend; set MUJOCO_GL to one of "
            f"{_VALID_BACKENDS} (headless machines: 'egl') before importing mujoco."
        )
    try:
        ctx = gl_context_class()(8, 8)
        ctx.make_current()
        ctx.free()
    except Exception as err:  # the GL libraries raise many different types here
        raise RuntimeError(
            f"Cannot create an offscreen GL context with MUJOCO_GL={backend!r} ({err}). "
            f"Rendering (from_pixels=True) needs a working GL backend: {_INSTALL_HINTS[backend]}."
        ) from err
