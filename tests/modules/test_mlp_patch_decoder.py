"""Tests for torchrl_oc.modules.mlp_patch_decoder.MLPPatchDecoder."""

import pytest
import torch

from torchrl_oc.modules import MLPPatchDecoder, SlotAttention


@pytest.mark.parametrize("batch", [(), (2,), (2, 3)])
def test_shapes_and_masks_sum_to_one(batch):
    decoder = MLPPatchDecoder(8, 12, num_patches=20, hidden=(16,))
    recon, masks, values = decoder(torch.randn(*batch, 5, 8))
    assert recon.shape == (*batch, 20, 12)
    assert masks.shape == (*batch, 5, 20) and values.shape == (*batch, 5, 20, 12)
    torch.testing.assert_close(masks.sum(-2), torch.ones(*batch, 20))
    torch.testing.assert_close(recon, (masks.unsqueeze(-1) * values).sum(-3))


def test_slot_permutation_permutes_masks_and_keeps_recon():
    torch.manual_seed(0)
    decoder = MLPPatchDecoder(8, 12, num_patches=20, hidden=(16, 16)).double()
    slots = torch.randn(3, 4, 8).double()
    perm = torch.tensor([1, 3, 0, 2])
    recon, masks, _ = decoder(slots)
    recon_p, masks_p, _ = decoder(slots[:, perm])
    torch.testing.assert_close(recon_p, recon)
    torch.testing.assert_close(masks_p, masks[:, perm])


@pytest.fixture
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_feature_autoencoder_steps_lower_the_loss(one_thread):
    torch.manual_seed(0)
    features = torch.randn(1, 16, 12).expand(8, 16, 12) + 0.1 * torch.randn(8, 16, 12)
    sa = SlotAttention(3, 8, input_dim=12, num_iterations=2)
    decoder = MLPPatchDecoder(8, 12, num_patches=16, hidden=(32, 32))
    optim = torch.optim.Adam([*sa.parameters(), *decoder.parameters()], lr=1e-2)
    losses = []
    for _ in range(60):
        recon, _, _ = decoder(sa(features)[0])
        loss = torch.nn.functional.mse_loss(recon, features)
        optim.zero_grad()
        loss.backward()
        optim.step()
        losses.append(loss.item())
    assert losses[-1] < 0.7 * losses[0], losses


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="num_patches must be a positive int"):
        MLPPatchDecoder(8, 12, num_patches=0)
    with pytest.raises(ValueError, match="hidden must be"):
        MLPPatchDecoder(8, 12, num_patches=4, hidden=(0,))
    with pytest.raises(ValueError, match="slot_dim=8"):
        MLPPatchDecoder(8, 12, num_patches=4, hidden=(4,))(torch.randn(2, 3, 7))
