"""Shared test setup: headless rendering is chosen by importing torchrl_oc first."""

import torchrl_oc  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
