"""Masks of a slot model and its object-discovery numbers (FG-ARI, mBO, image and video)."""

from __future__ import annotations

import torch
from tensordict import TensorDict
from torch import nn

from torchrl_oc.metrics import fg_ari, mbo, video_fg_ari, video_mbo
from torchrl_oc.modules import SlotAutoencoder
from torchrl_oc.utils.slot_data import frames_to_float

__all__ = ["evaluate_slot_model", "paint_mean_colour", "slot_masks"]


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
    features: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Decoder masks and reconstructions of ``images`` ``[N, 3, H, W]`` (or ``[E, T, ...]``).

    Masks on a patch grid (DINOSAUR) are upsampled bilinearly to the image size (they still sum
    to one over the slots); a model without a pixel decoder reports :func:`paint_mean_colour`.

    Keyword Args:
        recurrent (bool): for ``[E, T, 3, H, W]`` episodes: the slots of frame t start from
            those of frame t - 1 (through ``model.predict_slots`` where the model has one:
            temporally consistent slots), else every frame is encoded
            from freshly sampled slots (the same sample for every frame).
        features (torch.Tensor, optional): ``[..., N, F]`` patch features, one per image, that
            a feature model (DINOSAUR, the video model) groups instead of its ViT's.

    Returns:
        (masks ``[..., K, H, W]``, recon ``[..., 3, H, W]``).
    """
    gen = torch.Generator().manual_seed(seed)

    def run(x, slots, f, **kw):
        return model(x, slots, **kw) if f is None else model(x, slots, features=f, **kw)

    if features is not None and features.shape[:-2] != images.shape[:-3]:
        raise ValueError(
            f"features {tuple(features.shape)} must have one [N, F] per image of {tuple(images.shape)}."
        )
    if recurrent:
        if images.ndim != 5:
            raise ValueError(f"recurrent=True needs [E, T, 3, H, W] episodes, got {images.shape}.")
        slots, masks, recons = None, [], []
        for t in range(images.shape[1]):
            f = None if features is None else features[:, t]
            out = run(images[:, t], slots, f, generator=gen if slots is None else None)
            predict = getattr(model, "predict_slots", None)  # the video model's predictor
            slots = predict(out.slots) if callable(predict) else out.slots
            m, r = _masks_and_recon(out, images[:, t])
            masks.append(m)
            recons.append(r)
        return torch.stack(masks, 1), torch.stack(recons, 1)
    lead = images.shape[:-3]
    flat = images.reshape(-1, *images.shape[-3:])
    init = model.slot_attention.sample_slots((1,), generator=gen)
    flat_f = None if features is None else features.reshape(-1, *features.shape[-2:])
    masks, recons = [], []
    for i, chunk in enumerate(flat.split(batch_size)):
        f = None if flat_f is None else flat_f[i * batch_size : (i + 1) * batch_size]
        out = run(chunk, init.expand(chunk.shape[0], -1, -1), f)
        m, r = _masks_and_recon(out, chunk)
        masks.append(m)
        recons.append(r)
    masks, recons = torch.cat(masks), torch.cat(recons)
    return masks.reshape(*lead, *masks.shape[1:]), recons.reshape(*lead, *recons.shape[1:])


@torch.no_grad()
def evaluate_slot_model(
    model: SlotAutoencoder,
    frames: TensorDict,
    *,
    seed: int = 0,
    recurrent: bool = True,
    features: torch.Tensor | None = None,
) -> dict[str, float]:
    """Object-discovery numbers of ``model`` on ``[E, T]`` frames (segmentation read here only).

    ``features`` ``[E, T, N, F]``: what a feature model groups instead of its ViT's features
    (see :func:`slot_masks`).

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
        masks, recon = slot_masks(model, images, seed=seed, features=features)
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
            masks, _ = slot_masks(model, images, seed=seed, recurrent=True, features=features)
        out["video_fg_ari"] = float(video_fg_ari(masks, seg).nanmean())
        out["video_mbo"] = float(video_mbo(masks, seg).nanmean())
        return out
    finally:
        model.train(was_training)
