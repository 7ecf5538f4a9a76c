"""The per-pixel options of SpatialBroadcastDecoder / SlotAutoencoder.build and forward_at."""

from __future__ import annotations

import pytest
import torch

from torchrl_oc.modules import (
    SlotAutoencoder,
    SpatialBroadcastDecoder,
    load_slot_model,
    save_slot_model,
)


def _pointwise(**kw):
    return SpatialBroadcastDecoder(
        8, (6, 10), broadcast_size=None, channels=(16, 16), kernel_size=1, final_kernel_size=1, **kw
    )


def test_forward_at_equals_forward_at_those_pixels():
    torch.manual_seed(0)
    decoder = _pointwise()
    assert decoder.pointwise
    slots = torch.randn(2, 3, 4, 8)  # [*B, K, D] with *B = (2, 3)
    index = torch.randint(0, 60, (2, 3, 7))
    recon_p, masks_p = decoder.forward_at(slots, index)
    recon, masks, _ = decoder(slots)
    want_recon = recon.flatten(-2).gather(-1, index.unsqueeze(-2).expand(-1, -1, 3, -1))
    want_masks = masks.flatten(-2).gather(-1, index.unsqueeze(-2).expand(-1, -1, 4, -1))
    torch.testing.assert_close(recon_p, want_recon.transpose(-1, -2), atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(masks_p, want_masks, atol=1e-6, rtol=1e-5)
    # gradients reach every parameter
    recon_p.sum().backward()
    assert all(p.grad is not None for p in decoder.parameters())


def test_forward_at_needs_a_pointwise_decoder_and_good_indices():
    conv = SpatialBroadcastDecoder(8, 16, broadcast_size=8, channels=(8,))
    assert not conv.pointwise
    with pytest.raises(ValueError, match="per-pixel decoder"):
        conv.forward_at(torch.randn(1, 2, 8), torch.zeros(1, 3, dtype=torch.int64))
    decoder = _pointwise()
    with pytest.raises(ValueError, match="int64"):
        decoder.forward_at(torch.randn(1, 2, 8), torch.zeros(1, 3, dtype=torch.int32))
    with pytest.raises(ValueError, match="final_kernel_size"):
        SpatialBroadcastDecoder(8, 16, final_kernel_size=2)


def test_build_options_round_trip(tmp_path):
    model = SlotAutoencoder.build(
        16, 3, slot_dim=8, hidden=8, encoder_strides=(2, 1), encoder_kernel_size=3,
        broadcast_size=None, decoder_kernel_size=1, decoder_layers=2, decoder_hidden=12,
    )  # fmt: skip
    assert model.decoder.pointwise and model.encoder.kernel_size == 3
    assert model.decoder.cnn[0].out_channels == 12 and len(model.decoder.cnn) == 5
    loaded, _ = load_slot_model(save_slot_model(tmp_path / "m.pt", model))
    x = torch.rand(2, 3, 16, 16)
    gen = torch.Generator().manual_seed(0)
    init = model.slot_attention.sample_slots((2,), generator=gen)
    torch.testing.assert_close(loaded(x, init).masks, model(x, init).masks)
    # the defaults build what they always built
    default = SlotAutoencoder.build(16, 3, slot_dim=8, hidden=8, broadcast_size=4)
    assert default.decoder.cnn[-1].kernel_size == (3, 3) and default.encoder.kernel_size == 5
