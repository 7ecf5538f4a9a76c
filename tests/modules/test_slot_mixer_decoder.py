"""Tests of torchrl_oc.modules.slot_mixer_decoder."""

import pytest
import torch

from torchrl_oc.modules import SlotMixerDecoder


def _decoder():
    torch.manual_seed(0)
    return SlotMixerDecoder(16, 10, num_patches=12, num_blocks=1, num_heads=2, hidden=(32,))


@pytest.mark.parametrize("batch", [(), (3,), (2, 2)])
def test_shapes_and_masks_sum_to_one(batch):
    out, masks = _decoder()(torch.randn(*batch, 5, 16))
    assert out.shape == (*batch, 12, 10) and masks.shape == (*batch, 5, 12)
    torch.testing.assert_close(masks.sum(-2), torch.ones(*batch, 12))


def test_slot_order_permutes_the_masks_only():
    decoder = _decoder()
    slots = torch.randn(2, 5, 16)
    perm = torch.tensor([3, 0, 4, 1, 2])
    out, masks = decoder(slots)
    out_p, masks_p = decoder(slots[:, perm])
    torch.testing.assert_close(out_p, out, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(masks_p, masks[:, perm], atol=1e-6, rtol=1e-5)


def test_any_number_of_slots_and_gradients():
    decoder = _decoder()
    slots = torch.randn(2, 3, 16, requires_grad=True)
    out, masks = decoder(slots)
    out.sum().backward()
    assert slots.grad is not None and masks.shape == (2, 3, 12)
    with pytest.raises(ValueError, match="slot_dim=16"):
        decoder(torch.randn(2, 3, 8))
    with pytest.raises(ValueError, match="divisible by num_heads"):
        SlotMixerDecoder(10, 4, 4, num_heads=4)
