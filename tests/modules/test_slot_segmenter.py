"""SlotSegmenter: Slot Attention masks painted with mean colours (no decoder)."""

from __future__ import annotations

import pytest
import torch

from torchrl_oc.modules import SlotSegmenter, load_slot_model, save_slot_model
from torchrl_oc.transforms import SlotEncoderTransform


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.mark.parametrize("strides", [(1, 1), (2, 1)])
def test_masks_sum_to_one_and_recon_is_the_mean_colour(strides):
    torch.manual_seed(0)
    model = SlotSegmenter.build(16, 4, slot_dim=8, hidden=8, encoder_strides=strides)
    x = torch.rand(2, 3, 3, 16, 16)
    out = model(x)
    assert out.masks.shape == (2, 3, 4, 16, 16) and out.recon.shape == x.shape
    torch.testing.assert_close(out.masks.sum(-3), torch.ones(2, 3, 16, 16))
    h = 16 // strides[0]
    assert out.attention.shape == (2, 3, 4, h, h)
    # recon: each slot paints its mask-weighted mean colour
    m, px = out.masks[0, 0], x[0, 0]
    colours = (m[:, None] * px).sum((-2, -1)) / m.sum((-2, -1))[:, None]
    torch.testing.assert_close(out.recon[0, 0], (m[:, None] * colours[..., None, None]).sum(0))


def test_training_separates_two_colours():
    """Half red, half blue images at random splits: 100 steps make one slot per colour."""
    torch.manual_seed(0)
    model = SlotSegmenter.build(8, 2, slot_dim=16, hidden=16)
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)

    def batch(n=16):
        cut = torch.randint(2, 7, (n, 1, 1, 1))
        cols = torch.arange(8).view(1, 1, 1, 8)
        red = torch.tensor([1.0, 0.0, 0.0]).view(1, 3, 1, 1)
        blue = torch.tensor([0.0, 0.0, 1.0]).view(1, 3, 1, 1)
        left = (cols < cut).float().expand(n, 1, 8, 8)
        return left * red + (1 - left) * blue

    first = None
    for _ in range(150):
        x = batch()
        loss = (model(x).recon - x).pow(2).mean()
        first = float(loss.detach()) if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert float(loss) < 0.2 * first
    x = batch(4)
    masks = model(x).masks.argmax(1)  # [4, 8, 8]
    red = x[:, 0] > 0.5
    # every image is split along its colour boundary
    agree = torch.stack(
        [(masks[i] == masks[i][red[i]].mode().values).eq(red[i]).float().mean() for i in range(4)]
    )
    assert bool((agree > 0.95).all()), agree


def test_checkpoint_round_trip_and_transform(tmp_path):
    model = SlotSegmenter.build(16, 3, slot_dim=8, hidden=8)
    loaded, meta = load_slot_model(save_slot_model(tmp_path / "s.pt", model, steps=1))
    assert meta["model"] == "SlotSegmenter" and loaded.build_kwargs == model.build_kwargs
    init = model.slot_attention.sample_slots((2,), generator=torch.Generator().manual_seed(0))
    x = torch.rand(2, 3, 16, 16)
    torch.testing.assert_close(loaded(x, init).masks, model(x, init).masks)
    transform = SlotEncoderTransform.from_checkpoint(tmp_path / "s.pt")
    from tensordict import TensorDict

    td = transform._call(
        TensorDict({"pixels": torch.randint(0, 256, (16, 16, 3), dtype=torch.uint8)}, [])
    )
    assert td["slots", "mask"].shape == (3, 16, 16)


def test_bad_input():
    model = SlotSegmenter.build(16, 3, slot_dim=8, hidden=8)
    with pytest.raises(ValueError, match="built for"):
        model(torch.rand(1, 3, 8, 8))
    with pytest.raises(ValueError, match="image_size"):
        SlotSegmenter.build(0, 3)
