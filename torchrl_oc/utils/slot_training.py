"""Pre-training slot models on env frames: config, model, train step, evaluation, figure.

Slot Attention (Locatello et al. 2020, https://arxiv.org/abs/2006.15055) trained by pixel
reconstruction on the frames of :mod:`torchrl_oc.utils.slot_data` (``model="pixel"``), or
DINOSAUR (Seitzer et al. 2023, https://arxiv.org/abs/2209.14860) on the frozen features of a
small ViT pre-trained MAE-style (He et al. 2022, https://arxiv.org/abs/2111.06377) on the same
frames (``model="dinosaur"``: :func:`pretrain_mae`, then :func:`prepare_training_data` computes
the frozen features once and :func:`train_loss` reconstructs them). Small objects are most of
the difficulty on MultiObjectRearrange: a puck is ~1 % of a frame, so the mean pixel MSE hardly
sees it. Two levers here address that:

- a per-pixel MLP decoder trained on ``sample_pixels`` sampled pixels per image instead of the
  whole frame (:meth:`~torchrl_oc.modules.SpatialBroadcastDecoder.forward_at`: cheaper);
- of those pixels, a ``fg_fraction`` share is drawn in proportion to each pixel's distance
  from the per-pixel median of the training frames (the static background), so the
  reconstruction loss dwells on the arm and the pucks. No labels are used: the segmentation is
  read only by :func:`evaluate_slot_model`. For DINOSAUR the same weight is put on each
  patch's feature error (``fg_fraction`` of the patch's mean distance from the background).
"""

from __future__ import annotations

import dataclasses
import math
import shutil
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from tensordict import TensorDict
from torch import nn
from tqdm.auto import tqdm

from torchrl_oc.metrics import fg_ari, mbo, video_fg_ari, video_mbo
from torchrl_oc.modules import Dinosaur, MaskedAutoencoder, SlotAutoencoder, VideoSlotModel
from torchrl_oc.modules.slot_segmenter import SlotSegmenter
from torchrl_oc.objectives import TemporalSimilarityLoss
from torchrl_oc.utils.progress import ProgressLog
from torchrl_oc.utils.run_dir import atomic_save
from torchrl_oc.utils.slot_data import frames_to_float

__all__ = [
    "SlotTrainConfig",
    "background_image",
    "build_slot_model",
    "evaluate_slot_model",
    "copy_vit_checkpoint",
    "lr_factor",
    "paint_mean_colour",
    "patch_weights",
    "pixel_loss",
    "prepare_training_data",
    "pretrain_mae",
    "sample_pixel_index",
    "sample_batch",
    "save_slot_figure",
    "slot_masks",
    "train_loss",
    "video_loss",
]

#: the columns of ``mae_progress.csv`` (:func:`pretrain_mae`)
MAE_COLUMNS = ("step", "loss", "held_out_loss", "images_per_s", "wall_time_s")


@dataclasses.dataclass
class SlotTrainConfig:
    """How to build and train a slot model (every field is recorded in the checkpoint)."""

    model: Literal["pixel", "dinosaur", "video"] = "pixel"
    """``"pixel"``: Slot Attention on CNN features, pixel reconstruction; ``"dinosaur"``:
    :class:`~torchrl_oc.modules.Dinosaur` on a frozen MAE-pre-trained ViT, feature
    reconstruction; ``"video"``: :class:`~torchrl_oc.modules.VideoSlotModel` on the same ViT,
    recurrent over ``clip_length`` consecutive frames, temporal similarity loss plus
    ``feature_weight`` times feature reconstruction (VideoSAUR)."""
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
    """decoder channels (DINOSAUR: width of its MLP patch decoder)."""
    decoder_layers: int = 3
    """decoder hidden layers (DINOSAUR: of its MLP patch decoder)."""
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
    # DINOSAUR: the ViT and its MAE pre-training
    patch_size: int = 4
    """ViT patch size (a puck is ~5x5 pixels of a 64x64 frame: 4 gives a 16x16 grid)."""
    vit_dim: int = 64
    """ViT token size."""
    vit_depth: int = 3
    """ViT blocks."""
    vit_heads: int = 4
    """ViT attention heads."""
    vit_features: Literal["tokens", "keys"] = "tokens"
    """what DINOSAUR groups and reconstructs: the last block's ``tokens`` or attention ``keys``."""
    centre_features: bool = False
    """DINOSAUR / video: the decoder reconstructs each patch's features minus their mean at that
    patch over the training frames (the static scene taken out, so the slots have to explain
    what moves and differs; not in the papers); Slot Attention still reads the raw features."""
    vit_checkpoint: str = ""
    """a local file of ViT weights of these sizes to use instead of MAE pre-training ("": pre-train
    one with :func:`pretrain_mae`)."""
    mae_steps: int = 2000
    """MAE pre-training steps of the ViT."""
    mae_batch_size: int = 16
    """images per MAE step."""
    mae_lr: float = 1e-3
    """peak MAE learning rate (the same warm-up and cosine schedule over ``mae_steps``)."""
    mae_mask_ratio: float = 0.75
    """share of the patches the MAE masks."""
    mae_decoder_dim: int = 64
    """MAE decoder width."""
    mae_decoder_depth: int = 1
    """MAE decoder blocks."""
    # the video model (VideoSAUR)
    clip_length: int = 4
    """video: consecutive frames per training clip (the slots carried from frame to frame)."""
    sim_temperature: float = 0.075
    """video: temperature of the temporal similarity targets (VideoSAUR's MOVi value)."""
    feature_weight: float = 0.1
    """video: weight of the feature reconstruction next to the temporal similarity loss."""
    mixer_blocks: int = 2
    """video: transformer blocks of the SlotMixer decoder's allocator."""

    def check(self) -> None:
        """Raise ``ValueError`` / ``NotImplementedError`` for an unusable config."""
        if self.model not in ("pixel", "dinosaur", "video"):
            raise ValueError(f"unknown model {self.model!r}; choose pixel, dinosaur or video.")
        if self.slot_init not in ("gaussian", "learned"):
            raise ValueError(f"unknown slot_init {self.slot_init!r}; choose gaussian or learned.")
        if self.model in ("dinosaur", "video"):
            self._check_vit()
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

    def _check_vit(self) -> None:
        if self.slot_init != "gaussian":
            raise ValueError(
                f"model={self.model!r} has Gaussian initial slots only (Dinosaur.build, "
                "VideoSlotModel.build); pass slot_init='gaussian' (--slot-init gaussian)."
            )
        if self.sample_pixels:
            raise ValueError(
                f"model={self.model!r} reconstructs every patch; pass sample_pixels=0."
            )
        if self.model == "video":
            for name, low in (("clip_length", 2), ("mixer_blocks", 1)):
                value = getattr(self, name)
                if isinstance(value, bool) or not isinstance(value, int) or value < low:
                    raise ValueError(f"{name} must be an int >= {low}, got {value!r}.")
            if self.slot_dim % 4:
                raise ValueError(
                    f"model='video' needs slot_dim divisible by 4 (heads), got {self.slot_dim}."
                )
            if not self.sim_temperature > 0 or not self.feature_weight >= 0:
                raise ValueError("sim_temperature must be > 0 and feature_weight >= 0.")
        if self.vit_features not in ("tokens", "keys"):
            raise ValueError(f"vit_features must be 'tokens' or 'keys', got {self.vit_features!r}.")
        for name in (
            "patch_size",
            "vit_dim",
            "vit_depth",
            "vit_heads",
            "mae_batch_size",
            "mae_decoder_dim",
            "mae_decoder_depth",
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an int >= 1, got {value!r}.")
        if self.vit_dim % self.vit_heads:
            raise ValueError(
                f"vit_dim={self.vit_dim} must be divisible by vit_heads={self.vit_heads}."
            )
        if not self.vit_checkpoint and (
            isinstance(self.mae_steps, bool)
            or not isinstance(self.mae_steps, int)
            or self.mae_steps < 1
        ):
            raise ValueError(f"mae_steps must be an int >= 1, got {self.mae_steps!r}.")
        if not (math.isfinite(self.mae_lr) and self.mae_lr > 0):
            raise ValueError(f"mae_lr must be a positive number, got {self.mae_lr!r}.")
        if not 0.0 < self.mae_mask_ratio < 1.0:
            raise ValueError(f"mae_mask_ratio must be in (0, 1), got {self.mae_mask_ratio!r}.")
        if self.vit_checkpoint and not Path(self.vit_checkpoint).expanduser().is_file():
            raise FileNotFoundError(f"vit_checkpoint: no file at {self.vit_checkpoint}.")


def build_slot_model(
    cfg: SlotTrainConfig,
    image_size: int | Sequence[int],
    *,
    vit_checkpoint: str | Path | None = None,
) -> SlotAutoencoder | SlotSegmenter | Dinosaur:
    """The :class:`~torchrl_oc.modules.SlotAutoencoder` (or ``SlotSegmenter``, or ``Dinosaur``)
    ``cfg`` describes.

    Keyword Args:
        vit_checkpoint (path, optional): DINOSAUR's ViT weights (e.g. from :func:`pretrain_mae`);
            a random ViT without.

    Examples:
        >>> cfg = SlotTrainConfig(decoder="pixel_mlp", encoder_strides=(1, 2), slot_dim=8, hidden=8)
        >>> model = build_slot_model(cfg, 16)
        >>> model.decoder.pointwise, model.encoder.output_size(16, 16)
        (True, (8, 8))
        >>> type(build_slot_model(SlotTrainConfig(slot_dim=8, hidden=8), 16)).__name__  # default
        'SlotSegmenter'
        >>> cfg = SlotTrainConfig(model="dinosaur", slot_init="gaussian", vit_dim=16, vit_heads=2)
        >>> build_slot_model(cfg, 16).extractor.grid_size  # patch_size 4
        (4, 4)
    """
    cfg.check()
    if cfg.model == "video":
        return VideoSlotModel.build(
            image_size,
            cfg.num_slots,
            slot_dim=cfg.slot_dim,
            patch_size=cfg.patch_size,
            vit_dim=cfg.vit_dim,
            vit_depth=cfg.vit_depth,
            vit_heads=cfg.vit_heads,
            features=cfg.vit_features,
            vit_checkpoint=vit_checkpoint,
            predictor=True,
            num_heads=4,
            decoder_blocks=cfg.mixer_blocks,
            decoder_hidden=(cfg.decoder_hidden,) * cfg.decoder_layers,
            num_iterations=cfg.num_iterations,
        )
    if cfg.model == "dinosaur":
        return Dinosaur.build(
            image_size,
            cfg.num_slots,
            slot_dim=cfg.slot_dim,
            patch_size=cfg.patch_size,
            vit_dim=cfg.vit_dim,
            vit_depth=cfg.vit_depth,
            vit_heads=cfg.vit_heads,
            features=cfg.vit_features,
            vit_checkpoint=vit_checkpoint,
            decoder_hidden=(cfg.decoder_hidden,) * cfg.decoder_layers,
            num_iterations=cfg.num_iterations,
        )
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


def lr_factor(step: int, cfg: SlotTrainConfig, *, mae: bool = False) -> float:
    """Linear warm-up over ``warmup_steps``, then a cosine from 1 to 0.1 at ``total_steps``
    (``mae=True``: at ``mae_steps``, the warm-up capped at a tenth of them)."""
    total = cfg.mae_steps if mae else cfg.total_steps
    warmup = min(cfg.warmup_steps, total // 10) if mae else cfg.warmup_steps
    if step < warmup:
        return (step + 1) / warmup
    span = max(total - warmup, 1)
    progress = min((step - warmup) / span, 1.0)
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
) -> TensorDict:
    """What :func:`train_loss` reads, from uint8 episodes ``[E, T, H, W, 3]``.

    The pixel models read the frames themselves (``"pixels"``, batch ``[E * T]``); the ViT of
    DINOSAUR and of the video model is frozen, so its features are computed here once
    (``"features"`` ``[..., N, F]``, with each patch's loss ``"weight"`` ``[..., N]`` of
    :func:`patch_weights`, and the reconstruction ``"target"``: the features, minus their mean
    per patch over these frames with ``centre_features``), batch ``[E * T]`` for DINOSAUR and
    ``[E, T]`` for the video model (it trains on clips). :func:`sample_batch` draws from it.
    """
    lead = pixels.shape[:-3]
    flat = pixels.reshape(-1, *pixels.shape[-3:])
    if cfg.model == "pixel":
        return TensorDict({"pixels": flat}, batch_size=flat.shape[:1])
    features, weights = [], []
    for chunk in flat.split(batch_size):
        images = frames_to_float(chunk)
        features.append(model.extractor(images))
        weights.append(patch_weights(images, background, cfg.patch_size, cfg.fg_fraction))
    features = torch.cat(features)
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


def train_loss(
    model: nn.Module,
    batch: TensorDict,
    background: torch.Tensor,
    cfg: SlotTrainConfig,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """The training loss on a batch of :func:`prepare_training_data`.

    Pixel models: :func:`pixel_loss`. DINOSAUR: the feature-reconstruction MSE of its MLP patch
    decoder, each patch weighted by ``batch["weight"]`` (with ``fg_fraction=0`` and without
    ``centre_features`` it equals :class:`~torchrl_oc.objectives.FeatureReconstructionLoss`).
    """
    if cfg.model == "pixel":
        return pixel_loss(model, frames_to_float(batch["pixels"]), background, cfg, generator)
    if cfg.model == "video":
        return video_loss(model, batch, cfg, generator)
    slots, _ = model.slot_attention(model.projection(batch["features"]), generator=generator)
    recon, _, _ = model.decoder(slots)
    err = (recon.float() - batch["target"]).pow(2).mean(-1)  # [B, N]
    return (batch["weight"] * err).mean()


def video_loss(
    model: VideoSlotModel,
    batch: TensorDict,
    cfg: SlotTrainConfig,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """VideoSAUR's loss on clips of frozen features ``batch["features"]`` ``[B, L, N, F]``.

    The slots of frame t start from ``model.predict_slots`` of those of frame t - 1 (the first
    frame from sampled slots), as :meth:`~torchrl_oc.modules.VideoSlotModel.forward_video`
    does; the loss is :class:`~torchrl_oc.objectives.TemporalSimilarityLoss` (shift 1) plus
    ``cfg.feature_weight`` times the patch-weighted feature reconstruction MSE.
    """
    features = batch["features"]
    n = features.shape[-2]
    slots, logits, recons = None, [], []
    for t in range(features.shape[1]):
        grouped, _ = model.slot_attention(
            model.projection(features[:, t]), slots, generator=generator if slots is None else None
        )
        out, _ = model.decoder(grouped)
        logits.append(out[..., :n])
        recons.append(out[..., n:])
        slots = model.predict_slots(grouped)
    sim = TemporalSimilarityLoss(temperature=cfg.sim_temperature)(
        TensorDict(
            features=features,
            similarity_logits=torch.stack(logits, 1),
            batch_size=features.shape[:1],
        )
    )["loss_similarity"]
    err = (torch.stack(recons, 1).float() - batch["target"]).pow(2).mean(-1)  # [B, L, N]
    return sim + cfg.feature_weight * (batch["weight"] * err).mean()


def pretrain_mae(
    pixels: torch.Tensor,
    cfg: SlotTrainConfig,
    logdir: str | Path,
    *,
    held_out: torch.Tensor | None = None,
    eval_every: int = 250,
    stop_at: int | None = None,
    run_args: dict | None = None,
    progress: bool = False,
) -> Path | None:
    """MAE pre-training of DINOSAUR's ViT on uint8 frames ``[M, H, W, 3]``; resumable.

    A :class:`~torchrl_oc.modules.MaskedAutoencoder` of ``cfg``'s ViT sizes is trained
    ``cfg.mae_steps`` steps; every ``eval_every`` steps a row (mean training loss, the loss on
    up to 256 ``held_out`` frames with a fixed mask, images/s, wall time) goes to
    ``logdir/mae_progress.csv`` and the state to ``logdir/mae_checkpoint.pt``, from which a
    later call continues exactly. At the end the ViT's weights are written to ``logdir/vit.pt``
    (what :func:`build_slot_model` takes as ``vit_checkpoint``). A ``logdir/vit.pt`` already there
    is returned as it is.

    Keyword Args:
        stop_at (int, optional): checkpoint and return ``None`` at this step.
        run_args (dict, optional): stored in the checkpoint (the options of the run).

    Returns:
        Path: ``logdir/vit.pt``, or ``None`` when stopped by ``stop_at``.
    """
    logdir = Path(logdir)
    vit_path, ckpt_path = logdir / "vit.pt", logdir / "mae_checkpoint.pt"
    if vit_path.is_file():
        return vit_path
    image_size = tuple(pixels.shape[-3:-1])
    torch.manual_seed(cfg.seed)
    mae = MaskedAutoencoder.build(
        image_size,
        patch_size=cfg.patch_size,
        embed_dim=cfg.vit_dim,
        depth=cfg.vit_depth,
        num_heads=cfg.vit_heads,
        decoder_dim=cfg.mae_decoder_dim,
        decoder_depth=cfg.mae_decoder_depth,
        decoder_heads=max(h for h in (1, 2, 4) if cfg.mae_decoder_dim % h == 0),
        mask_ratio=cfg.mae_mask_ratio,
    )
    optim = torch.optim.AdamW(mae.parameters(), lr=cfg.mae_lr, weight_decay=0.05)
    sched = torch.optim.lr_scheduler.LambdaLR(optim, lambda s: lr_factor(s, cfg, mae=True))
    gen = torch.Generator().manual_seed(cfg.seed + 1)
    step, rows, wall = 0, [], 0.0
    if ckpt_path.is_file():
        ckpt = torch.load(ckpt_path, weights_only=False)
        mae.load_state_dict(ckpt["mae"])
        optim.load_state_dict(ckpt["optim"])
        sched.load_state_dict(ckpt["sched"])
        gen.set_state(ckpt["generator"])
        step, rows, wall = ckpt["step"], ckpt["rows"], ckpt["wall_time_s"]
    log = ProgressLog(logdir / "mae_progress.csv", MAE_COLUMNS, rows=rows)
    probe = None
    if held_out is not None:
        flat = held_out.reshape(-1, *held_out.shape[-3:])
        probe = flat[torch.linspace(0, flat.shape[0] - 1, min(256, flat.shape[0])).long()]

    def held_out_loss() -> float:
        if probe is None:
            return float("nan")
        mae.eval()
        g = torch.Generator().manual_seed(0)
        with torch.no_grad():
            total = sum(
                float(mae(frames_to_float(c), generator=g).loss) * c.shape[0]
                for c in probe.split(64)
            )
        mae.train()
        return total / probe.shape[0]

    stop = cfg.mae_steps if stop_at is None else min(stop_at, cfg.mae_steps)
    losses, t_block, n_block = [], time.perf_counter(), 0
    mae.train()
    bar = tqdm(total=cfg.mae_steps, initial=step, disable=not progress, desc="mae")
    while step < stop:
        t0 = time.perf_counter()
        idx = torch.randint(0, pixels.shape[0], (cfg.mae_batch_size,), generator=gen)
        loss = mae(frames_to_float(pixels[idx]), generator=gen).loss
        optim.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.grad_clip:
            torch.nn.utils.clip_grad_norm_(mae.parameters(), cfg.grad_clip)
        optim.step()
        sched.step()
        step += 1
        wall += time.perf_counter() - t0
        losses.append(float(loss.detach()))
        n_block += cfg.mae_batch_size
        bar.update(1)
        if step % eval_every == 0 or step in (cfg.mae_steps, stop):
            rate = n_block / (time.perf_counter() - t_block)
            row = {"step": step, "loss": sum(losses) / len(losses)}
            row.update(held_out_loss=held_out_loss(), images_per_s=rate, wall_time_s=wall)
            log.append(row)
            bar.write(
                f"mae step {step}: loss {row['loss']:.4f}, held out {row['held_out_loss']:.4f}"
            )
            atomic_save(
                {
                    "mae": mae.state_dict(),
                    "optim": optim.state_dict(),
                    "sched": sched.state_dict(),
                    "generator": gen.get_state(),
                    "step": step,
                    "rows": log.rows,
                    "wall_time_s": wall,
                    "args": run_args,
                },
                ckpt_path,
            )
            losses, t_block, n_block = [], time.perf_counter(), 0
    bar.close()
    if step < cfg.mae_steps:
        return None
    return atomic_save(mae.vit.state_dict(), vit_path)


def copy_vit_checkpoint(src: str | Path, logdir: str | Path) -> Path:
    """Copy a given ViT weight file to ``logdir/vit.pt`` (the run then holds what it used)."""
    dst = Path(logdir) / "vit.pt"
    if not dst.is_file():
        tmp = dst.with_name(dst.name + ".tmp")
        shutil.copyfile(Path(src).expanduser(), tmp)
        tmp.replace(dst)
    return dst


def paint_mean_colour(masks: torch.Tensor, images: torch.Tensor) -> torch.Tensor:
    """``[M, 3, H, W]``: every pixel the mask-weighted mix of the slots' mean colours.

    What :class:`~torchrl_oc.modules.slot_segmenter.SlotSegmenter` renders; the reconstruction
    reported for models that decode no pixels (DINOSAUR decodes features).

    Examples:
        >>> images = torch.rand(2, 3, 8, 8)
        >>> recon = paint_mean_colour(torch.ones(2, 1, 8, 8), images)  # one slot: the mean
        >>> bool(torch.allclose(recon, images.mean((-2, -1), keepdim=True).expand_as(recon)))
        True
    """
    weight = masks.unsqueeze(2)  # [M, K, 1, H, W]
    colour = (weight * images.unsqueeze(1)).sum((-2, -1)) / weight.sum((-2, -1)).clamp_min(1e-6)
    return (weight * colour[..., None, None]).sum(1)


def _masks_and_recon(out, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The model's masks at image resolution (bilinear from a patch grid) and its recon."""
    masks = out.masks
    if tuple(masks.shape[-2:]) != tuple(images.shape[-2:]):
        masks = nn.functional.interpolate(
            masks, size=images.shape[-2:], mode="bilinear", align_corners=False
        )
    recon = getattr(out, "recon", None)
    if recon is None:
        recon = paint_mean_colour(masks, images)
    return masks, recon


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

    Masks on a patch grid (DINOSAUR) are upsampled bilinearly to the image size (they still sum
    to one over the slots); a model without a pixel decoder reports :func:`paint_mean_colour`.

    Keyword Args:
        recurrent (bool): for ``[E, T, 3, H, W]`` episodes: the slots of frame t start from
            those of frame t - 1 (through ``model.predict_slots`` where the model has one:
            temporally consistent slots), else every frame is encoded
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
            predict = getattr(model, "predict_slots", None)  # the video model's predictor
            slots = predict(out.slots) if callable(predict) else out.slots
            m, r = _masks_and_recon(out, images[:, t])
            masks.append(m)
            recons.append(r)
        return torch.stack(masks, 1), torch.stack(recons, 1)
    lead = images.shape[:-3]
    flat = images.reshape(-1, *images.shape[-3:])
    init = model.slot_attention.sample_slots((1,), generator=gen)
    masks, recons = [], []
    for chunk in flat.split(batch_size):
        out = model(chunk, init.expand(chunk.shape[0], -1, -1))
        m, r = _masks_and_recon(out, chunk)
        masks.append(m)
        recons.append(r)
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
