"""Pre-training a pixel slot autoencoder: config, model, train step, evaluation, figure.

Slot Attention (Locatello et al. 2020, https://arxiv.org/abs/2006.15055) trained by pixel
reconstruction on the frames of :mod:`torchrl_oc.utils.slot_data`. Small objects are most of
the difficulty on MultiObjectRearrange: a puck is ~1 % of a frame, so the mean pixel MSE hardly
sees it. Two levers here address that:

- a per-pixel MLP decoder trained on ``sample_pixels`` sampled pixels per image instead of the
  whole frame (:meth:`~torchrl_oc.modules.SpatialBroadcastDecoder.forward_at`: cheaper);
- of those pixels, a ``fg_fraction`` share is drawn in proportion to each pixel's distance
  from the per-pixel median of the training frames (the static background), so the
  reconstruction loss dwells on the arm and the pucks. No labels are used: the segmentation is
  read only by :func:`evaluate_slot_model`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from tensordict import TensorDict
from torch import nn

from torchrl_oc.metrics import fg_ari, mbo, video_fg_ari, video_mbo
from torchrl_oc.modules import SlotAutoencoder
from torchrl_oc.modules.slot_segmenter import SlotSegmenter
from torchrl_oc.utils.slot_data import frames_to_float

__all__ = [
    "SlotTrainConfig",
    "background_image",
    "build_slot_model",
    "evaluate_slot_model",
    "lr_factor",
    "pixel_loss",
    "sample_pixel_index",
    "save_slot_figure",
    "slot_masks",
]


@dataclasses.dataclass
class SlotTrainConfig:
    """How to build and train the pixel slot model (every field is recorded in the checkpoint)."""

    model: Literal["pixel", "dinosaur", "video"] = "pixel"
    """which model: only ``"pixel"`` (Slot Attention autoencoder) is implemented."""
    num_slots: int = 10
    """slots; 4 pucks + arm + table + its grey borders need 7 at least (with 8, two pucks of a
    4-puck scene often share one); Fetch's multi-coloured arm takes more."""
    slot_dim: int = 32
    """slot and token size."""
    hidden: int = 16
    """encoder channels."""
    encoder_strides: tuple[int, ...] = (1, 1)
    """one stride per 3x3 encoder convolution (the feature map is 64 / prod(strides) wide)."""
    encoder_kernel_size: int = 3
    """encoder kernel."""
    decoder: Literal["pixel_mlp", "broadcast8", "mean_colour"] = "mean_colour"
    """``pixel_mlp``: per-pixel MLP of (slot, position), trainable on sampled pixels;
    ``broadcast8``: the paper's 8x8 broadcast + transposed convolutions (whole frames only);
    ``mean_colour``: no decoder, :class:`~torchrl_oc.modules.slot_segmenter.SlotSegmenter`
    (attention masks painted with each slot's mean colour; whole frames)."""
    decoder_hidden: int = 32
    """decoder channels."""
    decoder_layers: int = 3
    """decoder hidden layers."""
    num_iterations: int = 3
    """Slot Attention iterations."""
    slot_init: str = "learned"
    """initial slots: ``gaussian`` (sampled, Slot Attention) or ``learned`` (K learned queries,
    BO-QSA: the grouping then does not depend on a draw)."""
    batch_size: int = 16
    """images per step."""
    lr: float = 1e-3
    """peak Adam learning rate."""
    warmup_steps: int = 200
    """linear warm-up steps."""
    total_steps: int = 6000
    """training steps; the learning rate decays with a cosine to 10 % of its peak at the end."""
    sample_pixels: int = 0
    """pixels per image in the reconstruction loss (0: the whole frame; > 0 needs pixel_mlp)."""
    fg_fraction: float = 0.5
    """share of the sampled pixels drawn in proportion to their distance from the background
    (whole frames: each pixel's loss weight is ``1 - f + f * d / mean(d)``, d that distance)."""
    grad_clip: float = 1.0
    """gradient-norm clip (0: none)."""
    bf16: bool = False
    """bf16 autocast for the forward pass (fast only on CPUs with AMX / avx512_bf16)."""
    seed: int = 0
    """seed of the model, the batches and the slot noise."""

    def check(self) -> None:
        """Raise ``ValueError`` / ``NotImplementedError`` for an unusable config."""
        if self.model != "pixel":
            if self.model in ("dinosaur", "video"):
                raise NotImplementedError(
                    f"--model {self.model} is not implemented yet; use --model pixel."
                )
            raise ValueError(f"unknown model {self.model!r}; choose pixel, dinosaur or video.")
        if self.slot_init not in ("gaussian", "learned"):
            raise ValueError(f"unknown slot_init {self.slot_init!r}; choose gaussian or learned.")
        if self.decoder not in ("pixel_mlp", "broadcast8", "mean_colour"):
            raise ValueError(
                f"unknown decoder {self.decoder!r}; choose pixel_mlp, broadcast8 or mean_colour."
            )
        for name in (
            "num_slots",
            "slot_dim",
            "hidden",
            "decoder_hidden",
            "decoder_layers",
            "num_iterations",
            "batch_size",
            "total_steps",
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an int >= 1, got {value!r}.")
        for name in ("warmup_steps", "sample_pixels"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"{name} must be an int >= 0, got {value!r}.")
        if not (math.isfinite(self.lr) and self.lr > 0):
            raise ValueError(f"lr must be a positive number, got {self.lr!r}.")
        if not 0.0 <= self.fg_fraction <= 1.0:
            raise ValueError(f"fg_fraction must be in [0, 1], got {self.fg_fraction!r}.")
        if self.sample_pixels and self.decoder != "pixel_mlp":
            raise ValueError(
                "sample_pixels > 0 needs decoder='pixel_mlp' (a convolutional decoder renders "
                "whole frames); pass sample_pixels=0 for broadcast8 and mean_colour."
            )


def build_slot_model(
    cfg: SlotTrainConfig, image_size: int | Sequence[int]
) -> SlotAutoencoder | SlotSegmenter:
    """The :class:`~torchrl_oc.modules.SlotAutoencoder` (or ``SlotSegmenter``) ``cfg`` describes.

    Examples:
        >>> cfg = SlotTrainConfig(decoder="pixel_mlp", encoder_strides=(1, 2), slot_dim=8, hidden=8)
        >>> model = build_slot_model(cfg, 16)
        >>> model.decoder.pointwise, model.encoder.output_size(16, 16)
        (True, (8, 8))
        >>> type(build_slot_model(SlotTrainConfig(slot_dim=8, hidden=8), 16)).__name__  # default
        'SlotSegmenter'
    """
    cfg.check()
    if cfg.decoder == "mean_colour":
        return SlotSegmenter.build(
            image_size,
            cfg.num_slots,
            slot_dim=cfg.slot_dim,
            hidden=cfg.hidden,
            encoder_strides=tuple(cfg.encoder_strides),
            encoder_kernel_size=cfg.encoder_kernel_size,
            num_iterations=cfg.num_iterations,
            slot_init=cfg.slot_init,
        )
    if cfg.decoder == "pixel_mlp":
        dec = {"broadcast_size": None, "decoder_kernel_size": 1}
    else:
        dec = {"broadcast_size": 8, "decoder_kernel_size": 5}
    return SlotAutoencoder.build(
        image_size,
        cfg.num_slots,
        slot_dim=cfg.slot_dim,
        hidden=cfg.hidden,
        encoder_strides=tuple(cfg.encoder_strides),
        encoder_kernel_size=cfg.encoder_kernel_size,
        num_iterations=cfg.num_iterations,
        slot_init=cfg.slot_init,
        decoder_layers=cfg.decoder_layers,
        decoder_hidden=cfg.decoder_hidden,
        **dec,
    )


def lr_factor(step: int, cfg: SlotTrainConfig) -> float:
    """Linear warm-up over ``warmup_steps``, then a cosine from 1 to 0.1 at ``total_steps``."""
    if step < cfg.warmup_steps:
        return (step + 1) / cfg.warmup_steps
    span = max(cfg.total_steps - cfg.warmup_steps, 1)
    progress = min((step - cfg.warmup_steps) / span, 1.0)
    return 0.1 + 0.45 * (1.0 + math.cos(math.pi * progress))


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


def pixel_loss(
    model: SlotAutoencoder,
    images: torch.Tensor,
    background: torch.Tensor,
    cfg: SlotTrainConfig,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Reconstruction MSE of ``images`` ``[B, 3, H, W]`` (on sampled pixels if configured)."""
    if isinstance(model, SlotSegmenter) or not cfg.sample_pixels:
        out = model(images, generator=generator)
        err = (out.recon.float() - images).pow(2).mean(1)  # [B, H, W]
        if not cfg.fg_fraction:
            return err.mean()
        dist = (images - background).abs().sum(1)
        weight = dist / dist.mean((-2, -1), keepdim=True).clamp_min(1e-6)
        weight = 1.0 - cfg.fg_fraction + cfg.fg_fraction * weight
        return (weight * err).mean()
    tokens = model.encoder(images)
    slots, _ = model.slot_attention(tokens, generator=generator)
    index = sample_pixel_index(images, background, cfg.sample_pixels, cfg.fg_fraction, generator)
    recon, _ = model.decoder.forward_at(slots, index)  # [B, P, 3]
    target = images.flatten(2).gather(2, index.unsqueeze(1).expand(-1, 3, -1))
    return nn.functional.mse_loss(recon.float(), target.transpose(1, 2))


@torch.no_grad()
def slot_masks(
    model: SlotAutoencoder,
    images: torch.Tensor,
    *,
    batch_size: int = 64,
    seed: int = 0,
    recurrent: bool = False,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Decoder masks and reconstructions of ``images`` ``[N, 3, H, W]`` (or ``[E, T, ...]``).

    Keyword Args:
        recurrent (bool): for ``[E, T, 3, H, W]`` episodes: the slots of frame t start from
            those of frame t - 1 (temporally consistent slots), else every frame is encoded
            from freshly sampled slots (the same sample for every frame).

    Returns:
        (masks ``[..., K, H, W]``, recon ``[..., 3, H, W]``).
    """
    gen = torch.Generator().manual_seed(seed)
    if recurrent:
        if images.ndim != 5:
            raise ValueError(f"recurrent=True needs [E, T, 3, H, W] episodes, got {images.shape}.")
        slots, masks, recons = None, [], []
        for t in range(images.shape[1]):
            out = model(images[:, t], slots, generator=gen if slots is None else None)
            slots = out.slots
            masks.append(out.masks)
            recons.append(out.recon)
        return torch.stack(masks, 1), torch.stack(recons, 1)
    lead = images.shape[:-3]
    flat = images.reshape(-1, *images.shape[-3:])
    init = model.slot_attention.sample_slots((1,), generator=gen)
    masks, recons = [], []
    for chunk in flat.split(batch_size):
        out = model(chunk, init.expand(chunk.shape[0], -1, -1))
        masks.append(out.masks)
        recons.append(out.recon)
    masks, recons = torch.cat(masks), torch.cat(recons)
    return masks.reshape(*lead, *masks.shape[1:]), recons.reshape(*lead, *recons.shape[1:])


@torch.no_grad()
def evaluate_slot_model(
    model: SlotAutoencoder, frames: TensorDict, *, seed: int = 0, recurrent: bool = True
) -> dict[str, float]:
    """Object-discovery numbers of ``model`` on ``[E, T]`` frames (segmentation read here only).

    Returns:
        dict: ``fg_ari`` / ``mbo`` (mean over images), ``video_fg_ari`` / ``video_mbo`` (mean
        over episodes, slots carried from frame to frame when ``recurrent``), ``mse`` (all
        pixels) and ``puck_mse`` (mean squared error on the pucks' pixels only).
    """
    was_training = model.training
    model.eval()
    try:
        images = frames_to_float(frames["pixels"])
        seg = frames["segmentation"].long()
        masks, recon = slot_masks(model, images, seed=seed)
        err = (recon - images).pow(2).mean(-3)  # [E, T, H, W]
        n = frames["n_objects"][..., None, None]
        puck = (seg >= 1) & (seg <= n)
        out = {
            "fg_ari": float(fg_ari(masks, seg).nanmean()),
            "mbo": float(mbo(masks, seg).nanmean()),
            "mse": float(err.mean()),
            "puck_mse": float(err[puck].mean()),
        }
        if recurrent:
            masks, _ = slot_masks(model, images, seed=seed, recurrent=True)
        out["video_fg_ari"] = float(video_fg_ari(masks, seg).nanmean())
        out["video_mbo"] = float(video_mbo(masks, seg).nanmean())
        return out
    finally:
        model.train(was_training)


def _palette(k: int) -> np.ndarray:
    import matplotlib

    return np.array([matplotlib.colormaps["tab10"](i % 10)[:3] for i in range(k)])


@torch.no_grad()
def save_slot_figure(
    path: str | Path, model: SlotAutoencoder, frames: TensorDict, *, num: int = 6, seed: int = 0
) -> Path:
    """PNG of ``num`` frames: input, reconstruction, true segmentation, argmax slot masks and
    each slot's mask times the input (one row per slot)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    flat = frames.reshape(-1)
    pick = torch.linspace(0, flat.shape[0] - 1, num).long()
    sub = flat[pick]
    images = frames_to_float(sub["pixels"])
    was_training = model.training
    model.eval()
    try:
        masks, recon = slot_masks(model, images, seed=seed)
    finally:
        model.train(was_training)
    k = masks.shape[1]
    pal = _palette(max(k, 6))
    rows = 4 + k
    fig, axes = plt.subplots(rows, num, figsize=(1.4 * num, 1.4 * rows), squeeze=False)
    seg = sub["segmentation"].long().numpy()
    for j in range(num):
        img = images[j].permute(1, 2, 0).numpy()
        panels = [
            ("input", img),
            ("recon", recon[j].clamp(0, 1).permute(1, 2, 0).numpy()),
            ("true ids", pal[seg[j] % len(pal)] * (seg[j] > 0)[..., None]),
            ("slots", pal[masks[j].argmax(0).numpy()]),
        ]
        panels += [(f"slot {i}", img * masks[j, i].numpy()[..., None]) for i in range(k)]
        for i, (title, panel) in enumerate(panels):
            ax = axes[i, j]
            ax.imshow(np.clip(panel, 0, 1), interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            if j == 0:
                ax.set_ylabel(title, fontsize=7)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path
