"""Foreground adjusted Rand index (FG-ARI) of a predicted segmentation, per image or per video.

The standard object-discovery metric since MONet / IODINE / Slot Attention (Locatello et al.
2020, https://arxiv.org/abs/2006.15055): the adjusted Rand index (Hubert & Arabie 1985) between
the predicted slot assignment and the true object ids, computed over foreground pixels only
(true id 0, the background, is left out). The video version (SAVi, https://arxiv.org/abs/2111.12594;
VideoSAUR, https://arxiv.org/abs/2306.04829) joins each slot's masks over all frames into one tube,
so a slot that swaps objects between frames is penalised.

The value equals scikit-learn's ``adjusted_rand_score`` on the foreground pixels, special cases
included: 1.0 when the two partitions agree exactly (e.g. a single foreground pixel, or one object
covered by one slot). With no foreground pixel at all the index is undefined and NaN is returned,
so that ``torch.nanmean`` averages over the images that have objects.
"""

from __future__ import annotations

import torch

from torchrl_oc.metrics._segmentation import _check_and_flatten, _contingency

__all__ = ["fg_ari", "video_fg_ari"]


def _pairs(n: torch.Tensor) -> torch.Tensor:
    return n * (n - 1) / 2


def _ari_from_contingency(counts: torch.Tensor) -> torch.Tensor:
    """ARI of each ``[M, I, J]`` contingency table, scikit-learn's pair-confusion formula."""
    n = counts.sum(dim=(-2, -1))
    sum_ij = _pairs(counts).sum(dim=(-2, -1))
    sum_i = _pairs(counts.sum(dim=-1)).sum(dim=-1)  # pairs together in the truth
    sum_j = _pairs(counts.sum(dim=-2)).sum(dim=-1)  # pairs together in the prediction
    tp = sum_ij
    fn = sum_i - sum_ij
    fp = sum_j - sum_ij
    tn = _pairs(n) - tp - fn - fp
    denominator = (tp + fn) * (fn + tn) + (tp + fp) * (fp + tn)
    ari = 2.0 * (tp * tn - fn * fp) / torch.where(denominator == 0, 1.0, denominator)
    ari = torch.where((fn == 0) & (fp == 0), 1.0, ari)
    return torch.where(n == 0, float("nan"), ari)


def _fg_ari(
    pred_masks: torch.Tensor, true_ids: torch.Tensor, *, video: bool, ignore_background: bool
) -> torch.Tensor:
    name = "video_fg_ari" if video else "fg_ari"
    pred_ids, true_flat, num_slots, batch_shape = _check_and_flatten(
        pred_masks, true_ids, video=video, name=name
    )
    counts = _contingency(pred_ids, true_flat, num_slots)
    if ignore_background:
        counts = counts[:, 1:]
    return _ari_from_contingency(counts).reshape(batch_shape)


def fg_ari(
    pred_masks: torch.Tensor, true_ids: torch.Tensor, *, ignore_background: bool = True
) -> torch.Tensor:
    """Foreground adjusted Rand index of each image.

    Args:
        pred_masks (torch.Tensor): soft masks ``[*B, K, H, W]`` (float; each pixel goes to its
            argmax slot, ties to the lowest index), or hard slot ids ``[*B, H, W]`` (integer).
        true_ids (torch.Tensor): ground-truth object ids ``[*B, H, W]`` (integer, 0 =
            background).

    Keyword Args:
        ignore_background (bool): leave out the pixels with true id 0 (FG-ARI, the default);
            ``False`` gives the plain ARI over all pixels.

    Returns:
        torch.Tensor: ``[*B]`` float64 in ``[-0.5, 1]`` (1 = the slots split the foreground
        exactly as the objects do, about 0 = chance); 1.0 where the partitions agree exactly
        (one foreground pixel, or one object in one slot); NaN where an image has no
        foreground pixel.

    Examples:
        >>> import torch
        >>> true_ids = torch.tensor([[0, 1, 1], [0, 2, 2]])
        >>> masks = torch.zeros(3, 2, 3)  # 3 slots: background, object 1, object 2
        >>> masks[0, :, 0] = 1.0
        >>> masks[1, 0, 1:] = 1.0
        >>> masks[2, 1, 1:] = 1.0
        >>> fg_ari(masks, true_ids)
        tensor(1., dtype=torch.float64)
        >>> fg_ari(torch.zeros(2, 3, dtype=torch.long), true_ids)  # one slot for everything
        tensor(0., dtype=torch.float64)
        >>> fg_ari(masks, torch.zeros(2, 3, dtype=torch.long))  # no foreground
        tensor(nan, dtype=torch.float64)
    """
    return _fg_ari(pred_masks, true_ids, video=False, ignore_background=ignore_background)


def video_fg_ari(
    pred_masks: torch.Tensor, true_ids: torch.Tensor, *, ignore_background: bool = True
) -> torch.Tensor:
    """Foreground adjusted Rand index of each video, slots and objects joined over time (tubes).

    All frames of a video form one set of pixels: a slot is one segment across the whole clip, so
    the score drops when a slot changes object between frames (unlike the mean of per-frame
    :func:`fg_ari`).

    Args:
        pred_masks (torch.Tensor): soft masks ``[*B, T, K, H, W]`` (float, argmax over K), or
            hard slot ids ``[*B, T, H, W]`` (integer).
        true_ids (torch.Tensor): ground-truth object ids ``[*B, T, H, W]`` (integer, 0 =
            background), consistent over time.

    Keyword Args:
        ignore_background (bool): leave out the pixels with true id 0 (default ``True``).

    Returns:
        torch.Tensor: ``[*B]`` float64, as :func:`fg_ari` (NaN for a video without foreground).

    Examples:
        >>> import torch
        >>> true_ids = torch.tensor([[[1, 2]], [[1, 2]]])  # T=2 frames of 1x2 pixels
        >>> video_fg_ari(torch.tensor([[[0, 1]], [[0, 1]]]), true_ids)  # same slots: perfect
        tensor(1., dtype=torch.float64)
        >>> swapped = torch.tensor([[[0, 1]], [[1, 0]]])  # slots swap objects at t=1
        >>> video_fg_ari(swapped, true_ids), fg_ari(swapped, true_ids)
        (tensor(-0.5000, dtype=torch.float64), tensor([1., 1.], dtype=torch.float64))
    """
    return _fg_ari(pred_masks, true_ids, video=True, ignore_background=ignore_background)
