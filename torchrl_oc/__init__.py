"""torchrl_oc: object-centric perception and causal action influence for TorchRL.

Importing this package (1) defaults ``MUJOCO_GL`` to ``egl`` so MuJoCo renders headless, and
(2) imports torchrl, which loads triton before any MuJoCo GL context is created (creating a GL
context first segfaults the process with these torch wheels).
"""

from torchrl_oc.envs._rendering import ensure_gl_backend

ensure_gl_backend()

import torchrl  # noqa: E402,F401  (import order matters, see module docstring)

__version__ = "0.1.0"
