"""Tests for torchrl_oc.modules.slot_autoencoder.SlotAutoencoder."""

import pytest
import torch

from torchrl_oc.modules import CNNEncoder, SlotAttention, SlotAutoencoder, SpatialBroadcastDecoder


def _model(num_slots=3):
    torch.manual_seed(0)
    return SlotAutoencoder.build(
        32, num_slots, slot_dim=16, hidden=16, encoder_strides=(2, 2, 1, 1), num_iterations=2
    )


def _images(n, seed=0):
    """Random 32x32 scenes: a random background colour and two random coloured squares."""
    g = torch.Generator().manual_seed(seed)
    images = torch.rand(n, 3, 1, 1, generator=g).expand(n, 3, 32, 32).clone()
    for i in range(n):
        for _ in range(2):
            y, x = torch.randint(0, 24, (2,), generator=g).tolist()
            images[i, :, y : y + 8, x : x + 8] = torch.rand(3, 1, 1, generator=g)
    return images


@pytest.mark.parametrize("batch", [(), (2,), (2, 2)])
def test_shapes_any_batch_and_masks_sum_to_one(batch):
    model = _model()
    out = model(torch.rand(*batch, 3, 32, 32))
    assert out.recon.shape == (*batch, 3, 32, 32)
    assert out.masks.shape == (*batch, 3, 32, 32)
    assert out.slots.shape == (*batch, 3, 16)
    assert out.attention.shape == (*batch, 3, 8, 8)
    torch.testing.assert_close(out.masks.sum(-3), torch.ones(*batch, 32, 32))
    torch.testing.assert_close(out.attention.sum(-3), torch.ones(*batch, 8, 8))


def test_changed_number_of_slots_and_recurrent_slots():
    model = _model()
    pixels = torch.rand(2, 3, 32, 32)
    out = model(pixels, num_slots=5)
    assert out.masks.shape == (2, 5, 32, 32) and out.slots.shape == (2, 5, 16)
    again = model(pixels, out.slots)  # slots carried over, as from the previous frame
    assert again.slots.shape == (2, 5, 16)


@pytest.fixture
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_a_few_gradient_steps_lower_the_loss(one_thread):
    model = _model()
    images = _images(8)
    optim = torch.optim.Adam(model.parameters(), lr=2e-3)
    g = torch.Generator().manual_seed(0)
    losses = []
    for _ in range(15):
        out = model(images, generator=g)
        loss = torch.nn.functional.mse_loss(out.recon, images)
        optim.zero_grad()
        loss.backward()
        optim.step()
        losses.append(loss.item())
    with torch.no_grad():
        final = torch.nn.functional.mse_loss(model(images, generator=g).recon, images).item()
    assert final < 0.7 * losses[0], losses


def test_mismatched_parts_and_bad_inputs_raise():
    encoder = CNNEncoder(channels=(8,), out_dim=16)
    decoder = SpatialBroadcastDecoder(16, 32, broadcast_size=8, channels=(8, 8))
    with pytest.raises(ValueError, match="encoder.out_dim=16"):
        SlotAutoencoder(encoder, SlotAttention(3, 16, input_dim=12), decoder)
    with pytest.raises(ValueError, match="slot_attention.dim=12"):
        SlotAutoencoder(encoder, SlotAttention(3, 12, input_dim=16), decoder)
    with pytest.raises(ValueError, match="out_channels"):
        SlotAutoencoder(
            encoder,
            SlotAttention(3, 16),
            SpatialBroadcastDecoder(16, 32, channels=(8, 8), out_channels=1),
        )
    model = _model()
    with pytest.raises(ValueError, match="decoder renders"):
        model(torch.rand(2, 3, 64, 64))
    with pytest.raises(ValueError, match="uint8"):
        model(torch.zeros(2, 3, 32, 32, dtype=torch.uint8))
