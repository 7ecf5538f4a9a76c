"""Headless MuJoCo rendering: pick a GL backend before mujoco is imported, fail clearly.

MuJoCo reads ``MUJOCO_GL`` once, when it is first imported. :func:`ensure_gl_backend` sets it
to ``egl`` unless the user chose one, and :func:`check_gl_backend` turns the obscure failures of
a missing backend into an error that says what to install.
"""

from __future__ import annotations

import os

_VALID_BACKENDS = ("egl", "osmesa", "glfw")


def ensure_gl_backend() -> str:
    """Default ``MUJOCO_GL`` to ``egl`` (headless) unless it is already set; return it."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
    return os.environ["MUJOCO_GL"]


def check_gl_backend() -> None:
    """Raise a clear error if offscreen rendering cannot work in this process.

    Raises:
        RuntimeError: when ``MUJOCO_GL`` names an unknown backend or the backend's GL context
            cannot be created, with the command that fixes it.
    """
    backend = ensure_gl_backend()
    if backend not in _VALID_BACKENDS:
        raise RuntimeError(
            f"MUJOCO_GL={backend!r} is not a MuJoCo GL backend; set MUJOCO_GL to one of "
            f"{_VALID_BACKENDS} (headless machines: 'egl') before importing mujoco."
        )
    try:
        import mujoco

        ctx = mujoco.GLContext(8, 8)
        ctx.make_current()
        ctx.free()
    except Exception as err:  # the GL libraries raise many different types here
        hint = {
            "egl": "apt-get install -y libegl1 libgl1 (or set MUJOCO_GL=osmesa after "
            "apt-get install -y libosmesa6)",
            "osmesa": "apt-get install -y libosmesa6",
            "glfw": "a display (DISPLAY) is needed; on a headless machine use MUJOCO_GL=egl",
        }[backend]
        raise RuntimeError(
            f"Cannot create an offscreen GL context with MUJOCO_GL={backend!r} ({err}). "
            f"Rendering (from_pixels=True) needs a working GL backend: {hint}."
        ) from err
