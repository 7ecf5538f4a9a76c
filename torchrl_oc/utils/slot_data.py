"""Frames for slot-encoder pre-training: random-policy episodes of an env's pixels (+ segmentation).

The first stage of SMORL (Zadaianchuk et al. 2021, https://arxiv.org/abs/2011.14381) trains
the object encoder on images of random-policy episodes. :func:`collect_slot_frames` rolls out
:class:`~torchrl_oc.envs.multi_object_rearrange.MultiObjectRearrangeEnv` with several numbers of
pucks and returns a ``[E, T]`` TensorDict of uint8 ``"pixels"`` ``[E, T, H, W, 3]``; the
ground-truth ``"segmentation"`` ``[E, T, H, W]`` (0 background, 1..N pucks, N + 1 robot) is kept
for evaluation only, and ``"n_objects"`` ``[E, T]`` says how many pucks each episode has.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict

from torchrl_oc.utils.run_dir import atomic_save

__all__ = ["collect_slot_frames", "frames_to_float", "load_slot_frames", "save_slot_frames"]


def collect_slot_frames(
    n_objects: Sequence[int] = (2, 3, 4),
    *,
    episodes: int = 8,
    steps: int = 40,
    seed: int = 0,
    action_repeat: int = 4,
    env_kwargs: dict[str, Any] | None = None,
) -> TensorDict:
    """Roll out a random policy and record ``steps`` frames per episode (the reset one included).

    Args:
        n_objects (sequence of int): puck counts; ``episodes`` episodes of each, in this order.

    Keyword Args:
        episodes (int): episodes per puck count. Defaults to 8.
        steps (int): frames per episode (the reset frame and ``steps - 1`` random steps).
        seed (int): seed of the env layouts and of the actions.
        action_repeat (int): a uniform random action in ``[-1, 1]^2`` is held this many steps, so
            the arm travels across the table and sometimes pushes a puck. Defaults to 4.
        env_kwargs (dict, optional): more keyword arguments of ``MultiObjectRearrangeEnv``
            (``image_size``, ``camera_zoom``, ...).

    Returns:
        TensorDict: batch ``[E, T]`` with ``E = len(n_objects) * episodes``, ``T = steps``.

    Examples:
        >>> frames = collect_slot_frames((1, 2), episodes=1, steps=3, env_kwargs={"image_size": 32})
        >>> frames.batch_size, frames["pixels"].shape, frames["pixels"].dtype
        (torch.Size([2, 3]), torch.Size([2, 3, 32, 32, 3]), torch.uint8)
        >>> frames["n_objects"][:, 0].tolist(), int(frames["segmentation"][1].max())  # robot = N + 1
        ([1, 2], 3)
    """
    from torchrl_oc.envs.multi_object_rearrange import MultiObjectRearrangeEnv

    n_objects = tuple(n_objects)
    for name, value, low in (("episodes", episodes, 1), ("steps", steps, 1)):
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise ValueError(f"{name} must be an int >= {low}, got {value!r}.")
    if isinstance(action_repeat, bool) or not isinstance(action_repeat, int) or action_repeat < 1:
        raise ValueError(f"action_repeat must be an int >= 1, got {action_repeat!r}.")
    if not n_objects:
        raise ValueError("n_objects must name at least one puck count, e.g. (2, 3, 4).")
    kwargs = dict(env_kwargs or {})
    for reserved in ("from_pixels", "segmentation", "goal_pixels"):
        if reserved in kwargs:
            raise ValueError(f"env_kwargs may not set {reserved!r}: collect_slot_frames sets it.")
    rng = np.random.default_rng(seed)
    pixels, segs, counts = [], [], []
    for i, n in enumerate(n_objects):
        env = MultiObjectRearrangeEnv(
            n, from_pixels=True, segmentation=True, goal_pixels=False, **kwargs
        )
        try:
            env.set_seed(seed * 1000 + i)
            for _ in range(episodes):
                td = env.reset()
                ep_pix, ep_seg = [td["pixels"]], [td["segmentation"]]
                action = None
                for t in range(1, steps):
                    if action is None or (t - 1) % action_repeat == 0:
                        action = torch.as_tensor(rng.uniform(-1.0, 1.0, 2), dtype=torch.float32)
                    td = env.step(td.set("action", action))["next"]
                    ep_pix.append(td["pixels"])
                    ep_seg.append(td["segmentation"])
                    if td["done"].any():  # a short max_episode_steps: start a new layout
                        td = env.reset()
                pixels.append(torch.stack(ep_pix))
                segs.append(torch.stack(ep_seg).to(torch.uint8))
                counts.append(n)
        finally:
            env.close()
    e = len(counts)
    return TensorDict(
        {
            "pixels": torch.stack(pixels),
            "segmentation": torch.stack(segs),
            "n_objects": torch.tensor(counts).unsqueeze(-1).expand(e, steps).clone(),
        },
        batch_size=[e, steps],
    )


def frames_to_float(pixels: torch.Tensor) -> torch.Tensor:
    """uint8 ``[*B, H, W, 3]`` -> float ``[*B, 3, H, W]`` in ``[0, 1]`` (what the models read)."""
    if pixels.dtype != torch.uint8:
        raise ValueError(f"expected uint8 frames [*B, H, W, 3], got dtype {pixels.dtype}.")
    return pixels.movedim(-1, -3).float().div_(255.0)


def save_slot_frames(path: str | os.PathLike, frames: TensorDict, **info: Any) -> Path:
    """Write frames (and how they were collected) to ``path`` atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return atomic_save(
        {"frames": frames.to_dict(), "batch_size": list(frames.batch_size), "info": info}, path
    )


def load_slot_frames(path: str | os.PathLike) -> tuple[TensorDict, dict[str, Any]]:
    """Read what :func:`save_slot_frames` wrote: ``(frames, info)``."""
    payload = torch.load(Path(path), weights_only=False)
    frames = TensorDict(payload["frames"], batch_size=payload["batch_size"])
    return frames, payload["info"]
