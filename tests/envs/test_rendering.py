"""Tests of the GL backend check (torchrl_oc/envs/_rendering.py)."""

import os

import pytest

from torchrl_oc.envs._rendering import check_gl_backend, gl_context_class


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
