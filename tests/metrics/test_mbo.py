"""Tests for torchrl_oc.metrics.mbo: hand-built masks, a brute-force reference, video tubes."""

import math

import numpy as np
import pytest
import torch

from torchrl_oc.metrics import mbo, video_mbo


def _brute_force_mbo(pred_ids, true_ids, include_background=False):
    pred, true = np.asarray(pred_ids).reshape(-1), np.asarray(true_ids).reshape(-1)
    scores = []
    for obj in np.unique(true):
        if obj == 0 and not include_background:
            continue
        gt = true == obj
        best = 0.0
        for slot in np.unique(pred):
            pm = pred == slot
            best = max(best, (gt & pm).sum() / (gt | pm).sum())
        scores.append(best)
    return float(np.mean(scores)) if scores else float("nan")


def test_hand_constructed_masks():
    # 4x4 image: object 1 is the top-left 2x2 block, object 2 the right column, rest background
    true_ids = torch.zeros(4, 4, dtype=torch.long)
    true_ids[:2, :2] = 1
    true_ids[:, 3] = 2
    masks = torch.zeros(3, 4, 4)
    masks[0] = 1.0
    masks[0, :2, :3] = 0.0
    masks[1, :2, :3] = 1.0  # slot 1: top-left 2x3 block, covers object 1 (IoU 4/6)
    masks[0, :, 3] = 0.0
    masks[1, :2, 3] = 0.0
    masks[2, :, 3] = 1.0  # slot 2: exactly object 2 (IoU 1)
    assert float(mbo(masks, true_ids)) == pytest.approx((4 / 6 + 1.0) / 2)
    # background (8 pixels) best matches slot 0 (its 6 pixels, all background): IoU 6/8
    assert float(mbo(masks, true_ids, include_background=True)) == pytest.approx(
        (4 / 6 + 1.0 + 6 / 8) / 3
    )


def test_perfect_and_one_slot():
    true_ids = torch.tensor([[0, 1, 1], [2, 2, 0]])
    assert float(mbo(true_ids + 3, true_ids)) == 1.0
    # one slot for everything: each object's IoU is its area over the image's
    assert float(mbo(torch.zeros_like(true_ids), true_ids)) == pytest.approx(2 / 6)


def test_absent_ids_are_not_counted():
    true_ids = torch.tensor([[0, 0, 4, 4]])  # ids 1-3 absent from this image
    pred = torch.tensor([[0, 0, 1, 1]])
    assert float(mbo(pred, true_ids)) == 1.0
    batch = torch.stack([true_ids, torch.tensor([[1, 1, 0, 0]])])
    torch.testing.assert_close(
        mbo(torch.stack([pred, pred]), batch),
        torch.ones(2).double(),  # absent id 4 would give 0.5
    )


def test_empty_foreground_is_nan():
    out = mbo(torch.rand(2, 3, 4, 4), torch.zeros(2, 4, 4, dtype=torch.long))
    assert torch.isnan(out).all() and out.shape == (2,)
    assert (
        float(
            mbo(torch.rand(3, 4, 4), torch.zeros(4, 4, dtype=torch.long), include_background=True)
        )
        > 0
    )


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("include_background", [False, True])
def test_matches_brute_force_on_random_maps(seed, include_background):
    g = torch.Generator().manual_seed(seed)
    true_ids = torch.randint(0, 3 + seed, (2, 3, 7, 9), generator=g)
    masks = torch.rand(2, 3, 4 + seed, 7, 9, generator=g)
    out = mbo(masks, true_ids, include_background=include_background)
    assert out.shape == (2, 3) and out.dtype == torch.float64
    for idx in np.ndindex(2, 3):
        expected = _brute_force_mbo(masks[idx].argmax(0), true_ids[idx], include_background)
        assert math.isclose(float(out[idx]), expected, rel_tol=1e-12)


def test_video_tubes():
    true_ids = torch.tensor([[[1, 2]], [[1, 2]]])  # [T=2, 1, 2]
    same = torch.tensor([[[0, 1]], [[0, 1]]])
    swapped = torch.tensor([[[0, 1]], [[1, 0]]])
    assert float(video_mbo(same, true_ids)) == 1.0
    assert float(video_mbo(swapped, true_ids)) == pytest.approx(1 / 3)
    torch.testing.assert_close(mbo(swapped, true_ids), torch.ones(2).double())
    g = torch.Generator().manual_seed(0)
    ids = torch.randint(0, 4, (3, 4, 5, 5), generator=g)
    masks = torch.rand(3, 4, 6, 5, 5, generator=g)  # [B, T, K, H, W]
    out = video_mbo(masks, ids)
    for b in range(3):
        assert math.isclose(float(out[b]), _brute_force_mbo(masks[b].argmax(1), ids[b]))


def test_bad_inputs_raise():
    with pytest.raises(ValueError, match="true_ids must be an integer"):
        mbo(torch.rand(3, 4, 4), torch.rand(4, 4))
    with pytest.raises(ValueError, match="soft pred_masks"):
        mbo(torch.rand(3, 4, 5), torch.zeros(4, 4, dtype=torch.long))
