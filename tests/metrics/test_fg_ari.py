"""Tests for torchrl_oc.metrics.fg_ari: FG-ARI against scikit-learn, edge cases, video tubes."""

import math

import numpy as np
import pytest
import torch
from sklearn.metrics import adjusted_rand_score

from torchrl_oc.metrics import fg_ari, video_fg_ari


def _sklearn_fg_ari(pred_ids, true_ids, ignore_background=True):
    pred, true = np.asarray(pred_ids).reshape(-1), np.asarray(true_ids).reshape(-1)
    if ignore_background:
        keep = true != 0
        pred, true = pred[keep], true[keep]
    if true.size == 0:
        return float("nan")
    return adjusted_rand_score(true, pred)


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("ignore_background", [True, False])
def test_matches_sklearn_on_random_label_maps(seed, ignore_background):
    g = torch.Generator().manual_seed(seed)
    num_true, num_slots = 2 + seed % 4, 3 + seed
    true_ids = torch.randint(0, num_true, (2, 3, 9, 11), generator=g)
    pred_ids = torch.randint(0, num_slots, (2, 3, 9, 11), generator=g)
    # make the prediction partly informative so scores are spread, not all near 0
    agree = torch.rand(true_ids.shape, generator=g) < 0.2 * (seed % 5)
    pred_ids = torch.where(agree, true_ids, pred_ids)
    out = fg_ari(pred_ids, true_ids, ignore_background=ignore_background)
    assert out.shape == (2, 3) and out.dtype == torch.float64
    for idx in np.ndindex(2, 3):
        expected = _sklearn_fg_ari(pred_ids[idx], true_ids[idx], ignore_background)
        assert math.isclose(float(out[idx]), expected, rel_tol=1e-9, abs_tol=1e-12)


def test_soft_masks_use_argmax_over_slots():
    g = torch.Generator().manual_seed(3)
    true_ids = torch.randint(0, 4, (5, 8, 8), generator=g)
    masks = torch.rand(5, 6, 8, 8, generator=g).softmax(dim=1)
    out = fg_ari(masks, true_ids)
    hard = fg_ari(masks.argmax(dim=1), true_ids)
    torch.testing.assert_close(out, hard)
    for b in range(5):
        assert math.isclose(float(out[b]), _sklearn_fg_ari(masks[b].argmax(0), true_ids[b]))


@pytest.mark.parametrize("batch", [(), (4,), (2, 3)])
def test_batch_shapes(batch):
    true_ids = torch.randint(0, 3, (*batch, 6, 6))
    masks = torch.rand(*batch, 5, 6, 6)
    assert fg_ari(masks, true_ids).shape == batch
    video_masks = masks.unsqueeze(-4).expand(*batch, 2, 5, 6, 6)  # [*B, T, K, H, W]
    video_ids = true_ids.unsqueeze(-3).expand(*batch, 2, 6, 6)
    assert video_fg_ari(video_masks, video_ids).shape == batch


def test_invariant_to_slot_relabelling():
    g = torch.Generator().manual_seed(0)
    true_ids = torch.randint(0, 4, (3, 10, 10), generator=g)
    masks = torch.rand(3, 5, 10, 10, generator=g)
    perm = torch.randperm(5, generator=g)
    torch.testing.assert_close(fg_ari(masks[:, perm], true_ids), fg_ari(masks, true_ids))


def test_one_object():
    true_ids = torch.zeros(6, 6, dtype=torch.long)
    true_ids[1:4, 1:4] = 1
    one_slot = torch.zeros(6, 6, dtype=torch.long)
    assert float(fg_ari(one_slot, true_ids)) == 1.0  # one object in one slot: exact agreement
    split = one_slot.clone()
    split[1:4, 2:4] = 1  # the object split across two slots
    assert float(fg_ari(split, true_ids)) == pytest.approx(0.0, abs=1e-12)
    assert float(fg_ari(split, true_ids)) == pytest.approx(_sklearn_fg_ari(split, true_ids))


def test_single_foreground_pixel_is_one():
    true_ids = torch.zeros(4, 4, dtype=torch.long)
    true_ids[2, 1] = 5
    pred = torch.randint(0, 3, (4, 4))
    assert float(fg_ari(pred, true_ids)) == 1.0 == _sklearn_fg_ari(pred, true_ids)


def test_empty_foreground_is_nan_per_element():
    true_ids = torch.randint(1, 3, (3, 5, 5))
    true_ids[1] = 0  # second image has only background
    out = fg_ari(torch.rand(3, 4, 5, 5), true_ids)
    assert torch.isnan(out[1]) and not torch.isnan(out[[0, 2]]).any()
    assert not torch.isnan(fg_ari(torch.rand(4, 5, 5), true_ids[1], ignore_background=False))


def test_all_pixels_in_one_slot():
    true_ids = torch.tensor([[0, 1, 1], [2, 2, 3]])
    masks = torch.zeros(4, 2, 3)
    masks[2] = 1.0  # every pixel in slot 2
    assert float(fg_ari(masks, true_ids)) == pytest.approx(0.0, abs=1e-12)
    assert _sklearn_fg_ari(masks.argmax(0), true_ids) == pytest.approx(0.0, abs=1e-12)


def test_perfect_segmentation_is_one_and_background_is_ignored():
    true_ids = torch.tensor([[0, 0, 1, 1], [0, 2, 2, 3]])
    pred = true_ids + 10
    pred[0, 0] = 11  # background pixels assigned anywhere do not matter
    pred[1, 0] = 13
    assert float(fg_ari(pred, true_ids)) == 1.0
    assert float(fg_ari(pred, true_ids, ignore_background=False)) < 1.0


def test_video_is_ari_of_the_tubes():
    g = torch.Generator().manual_seed(1)
    true_ids = torch.randint(0, 4, (2, 5, 7, 7), generator=g)  # [B, T, H, W]
    masks = torch.rand(2, 5, 6, 7, 7, generator=g)  # [B, T, K, H, W]
    out = video_fg_ari(masks, true_ids)
    assert out.shape == (2,)
    for b in range(2):
        expected = _sklearn_fg_ari(masks[b].argmax(1), true_ids[b])
        assert math.isclose(float(out[b]), expected, rel_tol=1e-9)
    torch.testing.assert_close(video_fg_ari(masks.argmax(2), true_ids), out)


def test_video_penalises_slot_swaps_between_frames():
    true_ids = torch.zeros(4, 6, 6, dtype=torch.long)
    true_ids[:, :3, :] = 1
    true_ids[:, 3:, 1:] = 2
    pred = true_ids.clone()
    pred[2:] = torch.where(true_ids[2:] == 1, 2, torch.where(true_ids[2:] == 2, 1, 0))
    assert (fg_ari(pred, true_ids) == 1.0).all()  # every frame is perfect on its own
    assert float(video_fg_ari(pred, true_ids)) < 0.5


def test_bad_inputs_raise():
    true_ids = torch.randint(0, 3, (2, 6, 6))
    with pytest.raises(ValueError, match="integer tensor of object ids"):
        fg_ari(torch.rand(2, 4, 6, 6), true_ids.float())
    with pytest.raises(ValueError, match=r"\[\*B, K, H, W\]"):
        fg_ari(torch.rand(2, 4, 6, 5), true_ids)
    with pytest.raises(ValueError, match="hard"):
        fg_ari(torch.randint(0, 3, (2, 6, 5)), true_ids)
    with pytest.raises(ValueError, match="non-negative"):
        fg_ari(torch.rand(2, 4, 6, 6), true_ids - 1)
    with pytest.raises(ValueError, match="dtype torch.bool"):
        fg_ari(torch.rand(2, 4, 6, 6) > 0.5, true_ids)
    with pytest.raises(ValueError, match=r"\[\*B, T, H, W\]"):
        video_fg_ari(torch.rand(4, 6, 6), true_ids[0])
