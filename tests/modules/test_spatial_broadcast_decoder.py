"""Tests for torchrl_oc.modules.spatial_broadcast_decoder.SpatialBroadcastDecoder."""

import pytest
import torch

from torchrl_oc.modules import SpatialBroadcastDecoder


@pytest.mark.parametrize("batch", [(), (2,), (2, 3)])
@pytest.mark.parametrize(
    ("output_size", "broadcast_size"), [(16, 4), ((8, 16), (2, 4)), (8, None), (8, 8)]
)
def test_shapes_and_masks_sum_to_one(batch, output_size, broadcast_size):
    decoder = SpatialBroadcastDecoder(
        6, output_size, broadcast_size=broadcast_size, channels=(8, 8), out_channels=3
    )
    recon, masks, values = decoder(torch.randn(*batch, 5, 6))
    size = (output_size, output_size) if isinstance(output_size, int) else output_size
    assert recon.shape == (*batch, 3, *size)
    assert masks.shape == (*batch, 5, *size) and values.shape == (*batch, 5, 3, *size)
    torch.testing.assert_close(masks.sum(-3), torch.ones(*batch, *size))
    torch.testing.assert_close(recon, (masks.unsqueeze(-3) * values).sum(-4))


def test_slot_permutation_permutes_masks_and_keeps_recon():
    torch.manual_seed(0)
    decoder = SpatialBroadcastDecoder(6, 8, broadcast_size=4, channels=(8,)).double()
    slots = torch.randn(2, 4, 6).double()
    perm = torch.tensor([3, 1, 0, 2])
    recon, masks, _ = decoder(slots)
    recon_p, masks_p, _ = decoder(slots[:, perm])
    torch.testing.assert_close(recon_p, recon)
    torch.testing.assert_close(masks_p, masks[:, perm])


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="power of two"):
        SpatialBroadcastDecoder(6, 24, broadcast_size=8, channels=(8, 8))
    with pytest.raises(ValueError, match="power of two"):
        SpatialBroadcastDecoder(6, 64, broadcast_size=8, channels=(8, 8))  # needs 3 upsamplings
    with pytest.raises(ValueError, match="power of two"):
        SpatialBroadcastDecoder(6, (16, 32), broadcast_size=8, channels=(8, 8))
    with pytest.raises(ValueError, match="output_size must be a positive int or a pair"):
        SpatialBroadcastDecoder(6, (16, 16, 3))
    decoder = SpatialBroadcastDecoder(6, 8, broadcast_size=4, channels=(8,))
    with pytest.raises(ValueError, match="slot_dim=6"):
        decoder(torch.randn(2, 4, 5))
