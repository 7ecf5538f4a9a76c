"""Tests of torchrl_oc.modules.vit_feature_extractor (weights the test creates; no hub)."""

import pytest
import torch

from torchrl_oc.modules import ViTFeatureExtractor, load_vit_weights


def _extractor(**kwargs):
    torch.manual_seed(0)
    kwargs = {"patch_size": 8, "embed_dim": 32, "depth": 2, "num_heads": 2, **kwargs}
    return ViTFeatureExtractor.build(32, **kwargs)


@pytest.mark.parametrize("batch", [(), (3,), (2, 2)])
def test_shapes_any_batch(batch):
    extractor = _extractor()
    out = extractor(torch.rand(*batch, 3, 32, 32))
    assert out.shape == (*batch, 16, 32)
    assert extractor.grid_size == (4, 4) and extractor.num_patches == 16


def test_tokens_are_the_vit_block_outputs():
    extractor = _extractor()
    x = torch.rand(2, 3, 32, 32)
    vit = extractor.vit
    with torch.no_grad():
        reference = vit.forward_features((x - 0.5) / 0.5)[:, vit.num_prefix_tokens :]
    # forward_features ends with the final LayerNorm (per token); the extractor returns the
    # last block's output before it
    torch.testing.assert_close(vit.norm(extractor(x)), reference)


def test_keys_are_the_last_attention_keys():
    extractor = _extractor(features="keys")
    x = torch.rand(2, 3, 32, 32)
    captured = {}
    attn = extractor.vit.blocks[-1].attn
    hook = attn.qkv.register_forward_hook(lambda m, i, o: captured.setdefault("qkv", o))
    with torch.no_grad():
        extractor.vit.forward_features((x - 0.5) / 0.5)
    hook.remove()
    b, n, _ = captured["qkv"].shape
    keys = captured["qkv"].reshape(b, n, 3, 32)[:, :, 1]  # [q | k | v], heads concatenated
    torch.testing.assert_close(extractor(x), keys[:, extractor.vit.num_prefix_tokens :])
    assert not torch.allclose(extractor(x), _extractor(features="tokens")(x))


def test_frozen_by_default():
    extractor = _extractor()
    assert not any(p.requires_grad for p in extractor.parameters())
    extractor.train()
    assert not extractor.vit.training
    trainable = _extractor(frozen=False)
    trainable(torch.rand(1, 3, 32, 32)).sum().backward()
    assert trainable.vit.patch_embed.proj.weight.grad is not None


def test_local_checkpoint_round_trip(tmp_path):
    source = _extractor()
    torch.save(source.vit.state_dict(), tmp_path / "vit.pt")
    torch.save({"model": source.vit.state_dict()}, tmp_path / "wrapped.pt")
    torch.manual_seed(1)  # a different random init, replaced by the file's weights
    x = torch.rand(2, 3, 32, 32)
    for name in ("vit.pt", "wrapped.pt"):
        loaded = ViTFeatureExtractor.build(
            32, patch_size=8, embed_dim=32, depth=2, num_heads=2, checkpoint=tmp_path / name
        )
        torch.testing.assert_close(loaded(x), source(x))
    with pytest.raises(ValueError, match="does not fit this ViT"):
        ViTFeatureExtractor.build(
            32, patch_size=8, embed_dim=64, depth=2, num_heads=2, checkpoint=tmp_path / "vit.pt"
        )
    with pytest.raises(FileNotFoundError, match="no ViT checkpoint"):
        load_vit_weights(source.vit, tmp_path / "missing.pt")


def test_bad_input_is_named():
    extractor = _extractor()
    with pytest.raises(ValueError, match="fixed image size"):
        extractor(torch.rand(2, 3, 16, 16))
    with pytest.raises(ValueError, match="floats in"):
        extractor(torch.zeros(2, 3, 32, 32, dtype=torch.uint8))
    with pytest.raises(ValueError, match="multiples of patch_size"):
        ViTFeatureExtractor.build(30, patch_size=8)
