"""Tests of the GL backend check and the exit hook (torchrl_oc/envs/_rendering.py)."""

import gc
import os
import subprocess
import sys
import weakref

import pytest

from torchrl_oc.envs._rendering import (
    _OPEN_RENDERERS,
    _close_open_renderers,
    check_gl_backend,
    close_at_exit,
    gl_context_class,
)


def test_default_backend_is_headless_egl():
    # set by `import torchrl_oc` (conftest) unless the user chose one
    assert os.environ["MUJOCO_GL"] in ("egl", "osmesa", "glfw")
    check_gl_backend()  # works on these machines


def test_context_class_is_the_chosen_backend():
    backend = os.environ["MUJOCO_GL"]
    if backend == "glfw":
        pytest.skip("a display backend was chosen explicitly")
    assert gl_context_class().__module__ == f"mujoco.{backend}"


def test_unknown_backend_names_the_fix(monkeypatch):
    monkeypatch.setenv("MUJOCO_GL", "opengl42")
    with pytest.raises(RuntimeError, match="egl"):
        check_gl_backend()


_EXIT_SCRIPT = """
import torchrl_oc
from torchrl_oc.envs import make_env
envs = []
# Fetch first, each env rolled out before the next is made: a gymnasium viewer's frames come
# out black once another GL context was made current (see the issue 6 report)
for name, kwargs in (("FetchPush", {}), ("MultiObjectRearrange", {"n_objects": 1})):
    env = make_env(name, from_pixels=True, image_size=32, **kwargs)
    td = env.rollout(2)
    print(env.__class__.__name__, float(td["pixels"].float().std()))
    envs.append(env)
# no env.close(): the interpreter exits with both pixel envs open
"""


def test_exit_with_open_pixel_envs_is_clean():
    # used to print "Exception ignored in: <function GLContext.__del__ ...> AttributeError:
    # 'NoneType' object has no attribute 'eglGetCurrentContext'" (MultiObjectRearrange) at exit
    done = subprocess.run(
        [sys.executable, "-c", _EXIT_SCRIPT], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    for noise in ("Exception ignored", "GLContext.__del__", "EGLError", "eglDestroyContext"):
        assert noise not in done.stderr, done.stderr
    rendered = [line.split() for line in done.stdout.splitlines()]
    assert [name for name, _ in rendered] == ["FetchGymWrapper", "MultiObjectRearrangeEnv"]
    assert all(float(std) > 5 for _, std in rendered)  # real images were rendered


def test_exit_registry_does_not_keep_renderers_alive():
    class Renderer:
        closed = False

        def close(self):
            self.closed = True

    renderer = Renderer()
    close_at_exit(renderer)
    assert renderer in _OPEN_RENDERERS
    ref = weakref.ref(renderer)
    del renderer
    gc.collect()
    assert ref() is None
    # and the hook closes what is still open
    kept = Renderer()
    close_at_exit(kept)
    _close_open_renderers()
    assert kept.closed and kept not in _OPEN_RENDERERS


def test_dropping_a_renderer_leaves_the_others_drawing():
    """mjr_freeContext deletes GL objects by id in the current context: a renderer dropped while
    another's context is current used to delete that one's framebuffer (black frames after)."""
    import numpy as np

    from torchrl_oc.envs._rearrange_scene import RearrangeSim, SceneRenderer

    sim = RearrangeSim(1)
    sim.reset(np.array([[1.3, 0.75]]))
    keep = SceneRenderer(sim.model, 64, 64, geom_labels=sim.geom_labels)
    before, labels = keep.render(sim.data, segmentation=True)
    for _ in range(3):
        dropped = SceneRenderer(sim.model, 64, 64, geom_labels=sim.geom_labels)
        dropped.render(sim.data)
        keep.render(sim.data)  # its context is current when the other one goes
        del dropped
        gc.collect()
    after, _ = keep.render(sim.data, segmentation=True)
    puck = labels == 1
    assert before[puck].mean(0)[0] > 150  # the red puck
    np.testing.assert_array_equal(after, before)
    keep.close()
