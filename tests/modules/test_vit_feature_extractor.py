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


DINO = "vit_small_patch16_224.dino"


def _timm_vit(**kwargs):
    import timm

    torch.manual_seed(1)
    return timm.create_model(
        DINO, pretrained=False, num_classes=0, global_pool="", depth=1, **kwargs
    )


def test_from_timm_loads_a_local_dino_checkpoint(tmp_path):
    vit = _timm_vit(img_size=64)
    path = tmp_path / "dino.pth"
    # DINO's training-checkpoint layout: the teacher, keys under module.backbone.
    torch.save({"teacher": {f"module.backbone.{k}": v for k, v in vit.state_dict().items()}}, path)
    extractor = ViTFeatureExtractor.from_timm(DINO, path, image_size=64, depth=1)
    for (name, a), b in zip(extractor.vit.state_dict().items(), vit.state_dict().values()):
        assert torch.equal(a, b), name
    x = torch.rand(2, 3, 64, 64)
    mean = torch.tensor([0.485, 0.456, 0.406]).view(-1, 1, 1)
    std = torch.tensor([0.229, 0.224, 0.225]).view(-1, 1, 1)
    vit.eval()
    with torch.no_grad():
        t = vit.norm_pre(vit._pos_embed(vit.patch_embed((x - mean) / std)))
        reference = vit.blocks[0](t)[:, vit.num_prefix_tokens :]
    assert torch.allclose(extractor(x), reference, atol=1e-5)
    assert extractor.feature_dim == 384 and extractor.grid_size == (4, 4)
    assert not any(p.requires_grad for p in extractor.parameters())


def test_from_timm_resamples_a_224_checkpoint_and_reads_safetensors(tmp_path):
    from safetensors.torch import save_file

    vit = _timm_vit()  # 224 x 224: a 14 x 14 position embedding
    path = tmp_path / "model.safetensors"
    save_file({k: v.contiguous() for k, v in vit.state_dict().items()}, str(path))
    extractor = ViTFeatureExtractor.from_timm(DINO, path, image_size=64, depth=1, features="keys")
    assert extractor.vit.pos_embed.shape == (1, 1 + 16, 384)
    qkv = extractor.vit.blocks[0].attn.qkv.weight
    assert torch.equal(qkv, vit.blocks[0].attn.qkv.weight)
    assert extractor(torch.rand(1, 3, 64, 64)).shape == (1, 16, 384)


def test_from_timm_rejects_a_checkpoint_of_another_model(tmp_path):
    path = tmp_path / "other.pth"
    torch.save(_extractor().vit.state_dict(), path)  # embed_dim 32, not 384
    with pytest.raises(ValueError, match="does not fit this ViT"):
        ViTFeatureExtractor.from_timm(DINO, path, image_size=64, depth=1)
    with pytest.raises(FileNotFoundError):
        ViTFeatureExtractor.from_timm(DINO, tmp_path / "none.pth", depth=1)
