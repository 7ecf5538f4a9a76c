"""Headless MuJoCo rendering: check the GL backend and fail clearly when it cannot work.

MuJoCo picks its GL backend from ``MUJOCO_GL`` once, when it is first imported;
``import torchrl_oc`` defaults it to ``egl`` before that happens. :func:`check_gl_backend` turns
the obscure failures of a missing backend into an error that says what to install.

:func:`close_at_exit` closes the renderers that are still open when the interpreter exits,
before the GL libraries are torn down. Without it an unclosed pixel env prints
``Exception ignored in: GLContext.__del__ ... 'NoneType' object has no attribute
'eglGetCurrentContext'`` (the context is freed after the ``mujoco.egl`` module was cleared), or
an ``EGLError`` from ``eglDestroyContext`` (freed after ``mujoco.egl``'s own exit hook
terminated the EGL display).
"""

from __future__ import annotations

import atexit
import importlib
import os
import weakref

from torchrl._utils import logger as torchrl_logger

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


#: renderers to close at exit (weak: an env that is garbage collected is not kept alive here)
_OPEN_RENDERERS: weakref.WeakSet = weakref.WeakSet()


def close_at_exit(renderer) -> None:
    """Close ``renderer`` (any object with an idempotent ``close()``) at interpreter exit.

    Call it once the GL backend is initialised (after :func:`check_gl_backend` or once the
    renderer's context exists). ``mujoco.egl`` terminates its display in an ``atexit`` hook
    registered when the first context is made; ``atexit`` runs hooks last-in first-out, so the
    hook here is re-registered on every call and runs before that one, while EGL still works.
    Closing the env (``env.close()``) stays the right thing to do; this only covers the
    renderers nobody closed.
    """
    _OPEN_RENDERERS.add(renderer)
    atexit.unregister(_close_open_renderers)
    atexit.register(_close_open_renderers)


def _close_open_renderers() -> None:
    for renderer in list(_OPEN_RENDERERS):
        try:
            renderer.close()
        except Exception as err:  # best effort at exit: the GL libraries raise many types
            torchrl_logger.debug(f"Closing {renderer!r} at exit failed: {err!r}")
    _OPEN_RENDERERS.clear()
