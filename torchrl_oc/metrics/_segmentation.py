"""Shared input handling of the object-discovery metrics: predicted masks vs true ids.

Both :func:`~torchrl_oc.metrics.fg_ari.fg_ari` and :func:`~torchrl_oc.metrics.mbo.mbo` reduce
a prediction and a ground-truth segmentation to a contingency table ``n[b, i, j]``: the number of
pixels of true id ``i`` assigned to predicted slot ``j`` in batch element ``b``.
"""

from __future__ import annotations

import torch

__all__ = []


def _check_and_flatten(
    pred_masks: torch.Tensor, true_ids: torch.Tensor, *, video: bool, name: str
) -> tuple[torch.Tensor, torch.Tensor, int, torch.Size]:
    """Validate the inputs and return ``(pred_ids [M, P], true_ids [M, P], K, batch_shape)``.

    ``P`` is the number of pixels of one image (``H * W``) or of one video (``T * H * W``).
    """
    if not isinstance(pred_masks, torch.Tensor) or not isinstance(true_ids, torch.Tensor):
        raise TypeError(f"{name}: pred_masks and true_ids must be torch tensors.")
    if true_ids.dtype.is_floating_point or true_ids.dtype.is_complex:
        raise ValueError(
            f"{name}: true_ids must be an integer tensor of object ids (0 = background), got "
            f"dtype {true_ids.dtype}; pass the segmentation map, e.g. `seg.long()`."
        )
    spatial = 3 if video else 2  # (T,) H, W
    layout = "[*B, T, H, W]" if video else "[*B, H, W]"
    mask_layout = "[*B, T, K, H, W]" if video else "[*B, K, H, W]"
    if true_ids.ndim < spatial:
        raise ValueError(f"{name}: true_ids must be {layout}, got shape {tuple(true_ids.shape)}.")
    true_ids = true_ids.long()
    if true_ids.numel() and bool((true_ids < 0).any()):
        raise ValueError(f"{name}: true_ids must be non-negative (0 = background).")
    batch_shape = true_ids.shape[:-spatial]
    if pred_masks.dtype.is_floating_point:
        expected = (*batch_shape, *true_ids.shape[-spatial:-2], "K", *true_ids.shape[-2:])
        slot_dim = true_ids.ndim - 2  # K sits just before H, W in the masks
        ok = (
            pred_masks.ndim == true_ids.ndim + 1
            and pred_masks.shape[:slot_dim] == true_ids.shape[:slot_dim]
            and pred_masks.shape[slot_dim + 1 :] == true_ids.shape[-2:]
        )
        if not ok:
            raise ValueError(
                f"{name}: soft pred_masks must be {mask_layout} matching true_ids {layout}; got "
                f"pred_masks {tuple(pred_masks.shape)} and true_ids {tuple(true_ids.shape)} "
                f"(expected {expected}). Pass hard ids of true_ids' shape as an integer tensor."
            )
        num_slots = pred_masks.shape[slot_dim]
        if num_slots < 1:
            raise ValueError(f"{name}: pred_masks has no slot (K = 0).")
        pred_ids = pred_masks.argmax(dim=slot_dim)
    elif pred_masks.dtype == torch.bool or pred_masks.dtype.is_complex:
        raise ValueError(
            f"{name}: pred_masks must be soft masks (float, {mask_layout}) or hard slot ids "
            f"(integer, {layout}); got dtype {pred_masks.dtype}."
        )
    else:
        if pred_masks.shape != true_ids.shape:
            raise ValueError(
                f"{name}: hard (integer) pred_masks must have true_ids' shape {layout}; got "
                f"{tuple(pred_masks.shape)} and {tuple(true_ids.shape)}. Soft masks must be "
                "a float tensor with a slot dim K."
            )
        pred_ids = pred_masks.long()
        if pred_ids.numel() and bool((pred_ids < 0).any()):
            raise ValueError(f"{name}: hard pred_masks (slot ids) must be non-negative.")
        num_slots = int(pred_ids.max()) + 1 if pred_ids.numel() else 1
    num_pixels = 1
    for size in true_ids.shape[-spatial:]:
        num_pixels *= size
    return (
        pred_ids.reshape(-1, num_pixels),
        true_ids.reshape(-1, num_pixels),
        num_slots,
        batch_shape,
    )


def _contingency(pred_ids: torch.Tensor, true_ids: torch.Tensor, num_slots: int) -> torch.Tensor:
    """Counts ``n[m, i, j]`` of pixels with true id ``i`` and predicted id ``j``, float64."""
    num_true = int(true_ids.max()) + 1 if true_ids.numel() else 1
    flat = true_ids * num_slots + pred_ids
    counts = torch.zeros(
        true_ids.shape[0], num_true * num_slots, dtype=torch.float64, device=true_ids.device
    )
    counts.scatter_add_(1, flat, torch.ones_like(flat, dtype=torch.float64))
    return counts.reshape(-1, num_true, num_slots)
