"""Tests of torchrl_oc.objectives.pixel_reconstruction."""

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from torchrl_oc.modules import SlotAutoencoder
from torchrl_oc.objectives import PixelReconstructionLoss


@pytest.fixture(autouse=True)
def _one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_hand_cases():
    target = torch.rand(4, 3, 8, 8)
    td = TensorDict(pixels=target, recon=target.clone(), batch_size=[4])
    loss_fn = PixelReconstructionLoss()
    assert loss_fn(td)["loss_pixel"] == 0
    td["recon"] = target + 0.1
    torch.testing.assert_close(loss_fn(td)["loss_pixel"], torch.tensor(0.01))
    # one image off by 0.2 everywhere, the others exact: per-image errors (0.04, 0, 0, 0)
    td["recon"] = target.clone()
    td["recon"][1] += 0.2
    none = PixelReconstructionLoss(reduction="none")(td)["loss_pixel"]
    torch.testing.assert_close(none, torch.tensor([0.0, 0.04, 0.0, 0.0]))
    torch.testing.assert_close(
        PixelReconstructionLoss(reduction="sum", weight=3.0)(td)["loss_pixel"], torch.tensor(0.12)
    )


def test_raw_env_pixels_are_a_valid_target():
    raw = torch.randint(0, 256, (2, 5, 8, 8, 3), dtype=torch.uint8)  # [*B, H, W, C] uint8
    recon = raw.permute(0, 1, 4, 2, 3).float() / 255 + 0.5
    td = TensorDict(pixels=raw, recon=recon, batch_size=[2, 5])
    torch.testing.assert_close(PixelReconstructionLoss()(td)["loss_pixel"], torch.tensor(0.25))
    td["recon"] = recon[..., :4, :]
    with pytest.raises(ValueError, match="prediction has shape"):
        PixelReconstructionLoss()(td)


def test_keys_and_the_collector_mask():
    target = torch.zeros(3, 1, 2, 2)
    td = TensorDict(
        {"obs": target, "out": {"img": target + torch.tensor([1.0, 2.0, 3.0]).view(3, 1, 1, 1)}},
        batch_size=[3],
    )
    td["collector", "mask"] = torch.tensor([True, False, True])
    loss_fn = PixelReconstructionLoss()
    loss_fn.set_keys(pixels="obs", recon=("out", "img"))
    assert set(loss_fn.in_keys) == {"obs", ("out", "img")}
    # the masked image (error 4) is left out: mean of 1 and 9
    torch.testing.assert_close(loss_fn(td)["loss_pixel"], torch.tensor(5.0))


def test_trains_a_slot_autoencoder():
    torch.manual_seed(0)
    net = SlotAutoencoder.build(16, num_slots=3, slot_dim=16, hidden=16, num_iterations=1)
    model = TensorDictModule(
        net, in_keys=["pixels"], out_keys=["recon", "masks", "slots", "attention"]
    )
    loss_fn = PixelReconstructionLoss(model)
    assert loss_fn.in_keys == ["pixels"]
    images = torch.rand(8, 3, 1, 1).expand(8, 3, 16, 16).contiguous()  # flat random colours
    batch = TensorDict(pixels=images, batch_size=[8])
    optim = torch.optim.Adam(net.parameters(), lr=1e-3)
    losses = []
    for _ in range(30):
        loss = loss_fn(batch)["loss_pixel"]
        optim.zero_grad()
        loss.backward()
        optim.step()
        losses.append(loss.item())
    assert "recon" not in batch.keys()  # the input is not modified
    assert losses[-1] < 0.5 * losses[0]
