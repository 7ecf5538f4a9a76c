"""Tests of torchrl_oc.modules.mae: in-domain MAE pre-training for the ViT feature extractor."""

import pytest
import torch

from torchrl_oc.envs import make_env
from torchrl_oc.modules import MaskedAutoencoder, ViTFeatureExtractor

SIZES = {"patch_size": 8, "embed_dim": 32, "depth": 1, "num_heads": 2}


@pytest.fixture(autouse=True)
def _one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def frames():
    env = make_env("MultiObjectRearrange", n_objects=3, from_pixels=True, image_size=32)
    env.set_seed(0)
    pixels = env.rollout(16)["pixels"]
    env.close()
    return pixels.permute(0, 3, 1, 2).float() / 255


def test_masking_and_patchify():
    torch.manual_seed(0)
    mae = MaskedAutoencoder.build(32, mask_ratio=0.5, **SIZES)
    x = torch.rand(3, 3, 32, 32)
    out = mae(x, generator=torch.Generator().manual_seed(0))
    assert out.prediction.shape == (3, 16, 8 * 8 * 3)
    assert (out.mask.sum(-1) == 8).all()  # half of the 16 patches of every image
    again = mae(x, generator=torch.Generator().manual_seed(0))
    assert torch.equal(again.mask, out.mask)
    patches = mae.patchify(x)
    torch.testing.assert_close(patches[1, 5].reshape(8, 8, 3), x[1, :, 8:16, 8:16].permute(1, 2, 0))


def test_pretraining_on_env_frames_gives_loadable_vit_weights(tmp_path, frames):
    torch.manual_seed(0)
    mae = MaskedAutoencoder.build(32, decoder_dim=32, decoder_depth=1, decoder_heads=2, **SIZES)
    optim = torch.optim.Adam(mae.parameters(), lr=2e-3)
    g = torch.Generator().manual_seed(0)
    losses = []
    for _ in range(60):
        loss = mae(frames, generator=g).loss
        optim.zero_grad()
        loss.backward()
        optim.step()
        losses.append(loss.item())
    assert sum(losses[-5:]) / 5 < 0.8 * sum(losses[:5]) / 5
    torch.save(mae.vit.state_dict(), tmp_path / "vit.pt")
    extractor = ViTFeatureExtractor.build(32, checkpoint=tmp_path / "vit.pt", **SIZES)
    reference = ViTFeatureExtractor(mae.vit)(frames)  # the pre-trained encoder itself
    torch.testing.assert_close(extractor(frames), reference)
    random = ViTFeatureExtractor.build(32, **SIZES)
    assert not torch.allclose(random(frames), reference)


def test_bad_input_is_named():
    mae = MaskedAutoencoder.build(32, **SIZES)
    with pytest.raises(ValueError, match=r"pixels must be \[M, 3, 32, 32\]"):
        mae(torch.rand(2, 3, 16, 16))
    with pytest.raises(ValueError, match="mask_ratio"):
        MaskedAutoencoder(mae.vit, mask_ratio=1.0)
