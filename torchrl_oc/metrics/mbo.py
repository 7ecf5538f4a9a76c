"""Mean best overlap (mBO) of a predicted segmentation, per image or per video.

mBO (Pont-Tuset et al. 2017, used for object discovery by DINOSAUR, Seitzer et al. 2023,
https://arxiv.org/abs/2209.14860, and VideoSAUR, https://arxiv.org/abs/2306.04829) matches each
ground-truth object to the predicted mask of highest intersection over union (IoU) and averages
those IoUs over the objects. Unlike FG-ARI it rewards masks that follow object boundaries. Each
predicted mask is the set of pixels whose argmax slot it is, counted over the whole image
(background pixels included); by default the background is not one of the objects averaged over.
The video version joins the frames of each slot and of each object into tubes.
"""

from __future__ import annotations

import torch

from torchrl_oc.metrics._segmentation import _check_and_flatten, _contingency

__all__ = ["mbo", "video_mbo"]


def _mbo(
    pred_masks: torch.Tensor, true_ids: torch.Tensor, *, video: bool, include_background: bool
) -> torch.Tensor:
    name = "video_mbo" if video else "mbo"
    pred_ids, true_flat, num_slots, batch_shape = _check_and_flatten(
        pred_masks, true_ids, video=video, name=name
    )
    counts = _contingency(pred_ids, true_flat, num_slots)  # [M, I, J], I includes background
    true_area = counts.sum(dim=-1, keepdim=True)  # [M, I, 1]
    pred_area = counts.sum(dim=-2, keepdim=True)  # [M, 1, J]
    union = true_area + pred_area - counts
    iou = counts / union.clamp_min(1.0)
    best = iou.amax(dim=-1)  # [M, I]
    present = true_area.squeeze(-1) > 0
    if not include_background:
        best, present = best[:, 1:], present[:, 1:]
    num_objects = present.sum(dim=-1)
    total = torch.where(present, best, 0.0).sum(dim=-1)
    out = torch.where(num_objects > 0, total / num_objects.clamp_min(1), float("nan"))
    return out.reshape(batch_shape)


def mbo(
    pred_masks: torch.Tensor, true_ids: torch.Tensor, *, include_background: bool = False
) -> torch.Tensor:
    """Mean best overlap of each image: the mean over true objects of their best IoU.

    Args:
        pred_masks (torch.Tensor): soft masks ``[*B, K, H, W]`` (float; each pixel goes to its
            argmax slot), or hard slot ids ``[*B, H, W]`` (integer).
        true_ids (torch.Tensor): ground-truth object ids ``[*B, H, W]`` (integer, 0 =
            background). Ids absent from an image are not counted for it.

    Keyword Args:
        include_background (bool): count the background (id 0) as one more object. Defaults to
            ``False``.

    Returns:
        torch.Tensor: ``[*B]`` float64 in ``[0, 1]``; NaN where an image has no object to
        average over (no foreground pixel, with the default).

    Examples:
        >>> import torch
        >>> true_ids = torch.tensor([[0, 1, 1, 2]])
        >>> pred_ids = torch.tensor([[0, 1, 1, 1]])  # object 1 IoU 2/3, object 2 IoU 1/3
        >>> mbo(pred_ids, true_ids)
        tensor(0.5000, dtype=torch.float64)
        >>> mbo(pred_ids, true_ids, include_background=True)  # background IoU 1
        tensor(0.6667, dtype=torch.float64)
    """
    return _mbo(pred_masks, true_ids, video=False, include_background=include_background)


def video_mbo(
    pred_masks: torch.Tensor, true_ids: torch.Tensor, *, include_background: bool = False
) -> torch.Tensor:
    """Mean best overlap of each video, slots and objects joined over time (tubes).

    Args:
        pred_masks (torch.Tensor): soft masks ``[*B, T, K, H, W]`` (float, argmax over K), or
            hard slot ids ``[*B, T, H, W]`` (integer).
        true_ids (torch.Tensor): ground-truth object ids ``[*B, T, H, W]`` (integer, 0 =
            background), consistent over time.

    Keyword Args:
        include_background (bool): count the background as an object. Defaults to ``False``.

    Returns:
        torch.Tensor: ``[*B]`` float64, as :func:`mbo` (NaN for a video without objects).

    Examples:
        >>> import torch
        >>> true_ids = torch.tensor([[[1, 2]], [[1, 2]]])  # T=2 frames of 1x2 pixels
        >>> swapped = torch.tensor([[[0, 1]], [[1, 0]]])  # slots swap objects at t=1
        >>> video_mbo(swapped, true_ids), mbo(swapped, true_ids)
        (tensor(0.3333, dtype=torch.float64), tensor([1., 1.], dtype=torch.float64))
    """
    return _mbo(pred_masks, true_ids, video=True, include_background=include_background)
