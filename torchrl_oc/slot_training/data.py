"""Training data of the slot models: the background, pixel sampling, patch weights, batches."""

from __future__ import annotations

import torch
from tensordict import TensorDict
from torch import nn

from torchrl_oc.slot_training.config import SlotTrainConfig
from torchrl_oc.utils.slot_data import frames_to_float

__all__ = [
    "background_image",
    "patch_weights",
    "prepare_training_data",
    "sample_batch",
    "sample_pixel_index",
]


def background_image(pixels: torch.Tensor, max_frames: int = 512) -> torch.Tensor:
    """Per-pixel median of uint8 frames ``[..., H, W, 3]`` -> float ``[3, H, W]`` in ``[0, 1]``."""
    flat = pixels.reshape(-1, *pixels.shape[-3:])
    if flat.shape[0] > max_frames:
        flat = flat[torch.linspace(0, flat.shape[0] - 1, max_frames).long()]
    return frames_to_float(flat.median(dim=0).values)


def sample_pixel_index(
    images: torch.Tensor,
    background: torch.Tensor,
    num: int,
    fg_fraction: float,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """``[B, num]`` flat pixel indices: a ``fg_fraction`` share ~ distance to the background.

    Args:
        images (torch.Tensor): ``[B, 3, H, W]`` floats.
        background (torch.Tensor): ``[3, H, W]``.
        num (int): pixels per image.
        fg_fraction (float): share drawn with probability proportional to
            ``|image - background|_1 + 0.01``; the rest uniformly (with replacement).

    Examples:
        >>> images = torch.zeros(2, 3, 8, 8); images[:, :, 0, 0] = 1.0
        >>> index = sample_pixel_index(images, torch.zeros(3, 8, 8), 100, 1.0)
        >>> index.shape, bool((index == 0).float().mean() > 0.5)
        (torch.Size([2, 100]), True)
    """
    b, hw = images.shape[0], images.shape[-2] * images.shape[-1]
    n_fg = int(round(num * fg_fraction))
    parts = []
    if n_fg:
        dist = (images - background).abs().sum(1).flatten(1) + 0.01
        parts.append(torch.multinomial(dist, n_fg, replacement=True, generator=generator))
    if num - n_fg:
        parts.append(torch.randint(0, hw, (b, num - n_fg), generator=generator))
    return torch.cat(parts, dim=1)


def patch_weights(
    pixels: torch.Tensor, background: torch.Tensor, patch_size: int, fg_fraction: float
) -> torch.Tensor:
    """``[M, N]`` loss weight of each patch: ``1 - f + f * d / mean(d)``, ``d`` the patch's
    mean ``|image - background|_1`` (the pixel loss's weighting at patch resolution).

    Args:
        pixels (torch.Tensor): ``[M, 3, H, W]`` floats.
        background (torch.Tensor): ``[3, H, W]``.

    Examples:
        >>> images = torch.zeros(1, 3, 8, 8); images[0, :, :4, :4] = 1.0
        >>> patch_weights(images, torch.zeros(3, 8, 8), 4, 1.0)  # one patch differs
        tensor([[4., 0., 0., 0.]])
    """
    dist = (pixels - background).abs().sum(1, keepdim=True)
    dist = nn.functional.avg_pool2d(dist, patch_size).flatten(1)  # [M, N]
    weight = dist / dist.mean(-1, keepdim=True).clamp_min(1e-6)
    return 1.0 - fg_fraction + fg_fraction * weight


@torch.no_grad()
def prepare_training_data(
    model: nn.Module,
    pixels: torch.Tensor,
    background: torch.Tensor,
    cfg: SlotTrainConfig,
    *,
    batch_size: int = 64,
    features: torch.Tensor | None = None,
) -> TensorDict:
    """What :func:`train_loss` reads, from uint8 episodes ``[E, T, H, W, 3]``.

    The pixel models read the frames themselves (``"pixels"``, batch ``[E * T]``); the ViT of
    DINOSAUR and of the video model is frozen, so its features are computed here once
    (``"features"`` ``[..., N, F]``, with each patch's loss ``"weight"`` ``[..., N]`` of
    :func:`patch_weights`, and the reconstruction ``"target"``: the features, minus their mean
    per patch over these frames with ``centre_features``), batch ``[E * T]`` for DINOSAUR and
    ``[E, T]`` for the video model (it trains on clips). :func:`sample_batch` draws from it.
    ``features`` ``[E, T, N, F]``, when given, are used instead of the ViT's (known features,
    to check the slot machinery on them).
    """
    lead = pixels.shape[:-3]
    flat = pixels.reshape(-1, *pixels.shape[-3:])
    if cfg.model == "pixel":
        return TensorDict({"pixels": flat}, batch_size=flat.shape[:1])
    given, features, weights = features, [], []
    for chunk in flat.split(batch_size):
        images = frames_to_float(chunk)
        if given is None:
            features.append(model.extractor(images))
        weights.append(patch_weights(images, background, cfg.patch_size, cfg.fg_fraction))
    if given is None:
        features = torch.cat(features)
    else:
        features = given.reshape(flat.shape[0], *given.shape[-2:]).float()
    target = features - features.mean(0) if cfg.centre_features else features
    data = TensorDict(
        {"features": features, "target": target, "weight": torch.cat(weights)},
        batch_size=flat.shape[:1],
    )
    return data.reshape(*lead) if cfg.model == "video" else data


def sample_batch(
    data: TensorDict, cfg: SlotTrainConfig, generator: torch.Generator | None = None
) -> TensorDict:
    """``batch_size`` random frames of :func:`prepare_training_data` (the video model: random
    clips of ``clip_length`` consecutive frames, ``[B, L]``).

    Examples:
        >>> data = TensorDict({"x": torch.arange(12).reshape(3, 4)}, batch_size=[3, 4])
        >>> cfg = SlotTrainConfig(model="video", slot_init="gaussian", batch_size=2, clip_length=3)
        >>> clip = sample_batch(data, cfg, torch.Generator().manual_seed(0))["x"]
        >>> clip.shape, bool(((clip[:, 1:] - clip[:, :-1]) == 1).all())
        (torch.Size([2, 3]), True)
    """
    if cfg.model != "video":
        return data[torch.randint(0, data.shape[0], (cfg.batch_size,), generator=generator)]
    e, t = data.shape
    if t < cfg.clip_length:
        raise ValueError(f"episodes of {t} frames are shorter than clip_length={cfg.clip_length}.")
    episode = torch.randint(0, e, (cfg.batch_size, 1), generator=generator)
    start = torch.randint(0, t - cfg.clip_length + 1, (cfg.batch_size, 1), generator=generator)
    return data[episode, start + torch.arange(cfg.clip_length)]
