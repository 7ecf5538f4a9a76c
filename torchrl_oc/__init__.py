"""torchrl_oc: object-centric perception and causal action influence for TorchRL.

Importing this package (1) defaults ``MUJOCO_GL`` to ``egl`` so MuJoCo renders headless — this
must happen before anything imports mujoco, and ``import torchrl.envs`` does — and (2) imports
torchrl, which loads triton before any MuJoCo GL context is created (creating a GL context
first segfaults the process with these torch wheels).
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
if os.environ["MUJOCO_GL"] in ("egl", "osmesa"):
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

import torchrl  # noqa: E402,F401  (import order matters, see module docstring)

__version__ = "0.1.0"
