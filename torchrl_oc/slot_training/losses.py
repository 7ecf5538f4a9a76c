"""Training losses of the slot models: pixel reconstruction, DINOSAUR's feature
reconstruction and VideoSAUR's temporal similarity."""

from __future__ import annotations

import torch
from tensordict import TensorDict
from torch import nn

from torchrl_oc.modules import SlotAutoencoder, VideoSlotModel
from torchrl_oc.modules.slot_segmenter import SlotSegmenter
from torchrl_oc.objectives import TemporalSimilarityLoss
from torchrl_oc.slot_training.config import SlotTrainConfig
from torchrl_oc.slot_training.data import sample_pixel_index
from torchrl_oc.utils.slot_data import frames_to_float

__all__ = ["pixel_loss", "train_loss", "video_loss"]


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
