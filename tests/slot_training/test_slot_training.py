"""Pieces of torchrl_oc.slot_training: MAE pre-training (resume), batches, masks, losses, precision."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from torchrl_oc.slot_training import (
    SlotTrainConfig,
    build_slot_model,
    paint_mean_colour,
    patch_weights,
    prepare_training_data,
    pretrain_mae,
    sample_batch,
    slot_masks,
    train_loss,
)
from torchrl_oc.utils import ProgressLog

VIT = dict(slot_init="gaussian", num_slots=3, slot_dim=8, patch_size=4, vit_dim=16, vit_heads=2,
           vit_depth=1, decoder_hidden=16, decoder_layers=1, batch_size=4, mae_steps=4,
           mae_batch_size=4, mae_decoder_dim=16, warmup_steps=2)  # fmt: skip


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture
def pixels():
    return torch.randint(0, 256, (3, 5, 16, 16, 3), dtype=torch.uint8)  # [E, T, H, W, 3]


def test_pretrain_mae_resumes_exactly(pixels, tmp_path):
    cfg = SlotTrainConfig(model="dinosaur", **VIT)
    flat = pixels.reshape(-1, 16, 16, 3)
    straight = pretrain_mae(flat, cfg, tmp_path / "a", held_out=pixels[:1], eval_every=2)
    assert pretrain_mae(flat, cfg, tmp_path / "b", eval_every=2, stop_at=2) is None
    assert not (tmp_path / "b" / "vit.pt").exists()
    split = pretrain_mae(flat, cfg, tmp_path / "b", eval_every=2)
    a, b = torch.load(straight, weights_only=True), torch.load(split, weights_only=True)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    rows_a = ProgressLog.read(tmp_path / "a" / "mae_progress.csv")
    rows_b = ProgressLog.read(tmp_path / "b" / "mae_progress.csv")
    assert [r["loss"] for r in rows_a] == [r["loss"] for r in rows_b]
    assert torch.isfinite(torch.tensor(rows_a[-1]["held_out_loss"]))
    # a finished run returns its file untouched; the weights load into DINOSAUR's extractor
    assert pretrain_mae(flat, cfg, tmp_path / "a") == straight
    model = build_slot_model(cfg, 16, vit_checkpoint=straight)
    assert torch.equal(model.extractor.vit.pos_embed, a["pos_embed"])


def test_dinosaur_data_batches_and_loss(pixels):
    cfg = SlotTrainConfig(model="dinosaur", **VIT)
    model = build_slot_model(cfg, 16)
    bg = torch.zeros(3, 16, 16)
    data = prepare_training_data(model, pixels, bg, cfg)
    assert data.batch_size == (15,) and data["features"].shape == (15, 16, 16)
    assert torch.allclose(data["weight"].mean(-1), torch.ones(15))  # weights average to 1
    batch = sample_batch(data, cfg, torch.Generator().manual_seed(0))
    loss = train_loss(model, batch, bg, cfg)
    loss.backward()
    assert model.extractor.vit.pos_embed.grad is None  # the ViT stays frozen
    assert model.decoder.position_embedding.grad is not None
    assert torch.equal(data["target"], data["features"])
    centred = prepare_training_data(
        model, pixels, bg, SlotTrainConfig(**{**cfg.__dict__, "centre_features": True})
    )
    assert torch.allclose(centred["target"].mean(0), torch.zeros(16, 16), atol=1e-5)
    assert torch.allclose(centred["target"] - data["features"], -data["features"].mean(0))


def test_video_data_is_clips_of_episodes(pixels):
    cfg = SlotTrainConfig(model="video", clip_length=3, mixer_blocks=1, **VIT)
    model = build_slot_model(cfg, 16)
    data = prepare_training_data(model, pixels, torch.zeros(3, 16, 16), cfg)
    assert data.batch_size == (3, 5)
    batch = sample_batch(data, cfg, torch.Generator().manual_seed(0))
    assert batch.batch_size == (4, 3)
    loss = train_loss(model, batch, torch.zeros(3, 16, 16), cfg)
    assert loss.ndim == 0 and torch.isfinite(loss)
    with pytest.raises(ValueError, match="shorter than clip_length"):
        sample_batch(data[:, :2], cfg)


def test_patch_masks_are_upsampled_and_painted():
    cfg = SlotTrainConfig(model="dinosaur", **VIT)
    model = build_slot_model(cfg, 16).eval()
    images = torch.rand(2, 4, 3, 16, 16)
    masks, recon = slot_masks(model, images)
    assert masks.shape == (2, 4, 3, 16, 16) and recon.shape == images.shape
    assert torch.allclose(masks.sum(2), torch.ones(2, 4, 16, 16), atol=1e-5)
    video, _ = slot_masks(model, images, recurrent=True)
    assert video.shape == masks.shape
    flat = images.reshape(-1, 3, 16, 16)
    assert torch.allclose(
        recon.reshape(-1, 3, 16, 16), paint_mean_colour(masks.flatten(0, 1), flat)
    )


def test_patch_weights_follow_the_pixel_weighting():
    images = torch.zeros(2, 3, 8, 8)
    images[:, :, 4:, 4:] = 0.5
    w = patch_weights(images, torch.zeros(3, 8, 8), 4, 0.5)
    assert torch.allclose(w, torch.tensor([[0.5, 0.5, 0.5, 2.5]]).expand(2, -1))
    assert torch.equal(patch_weights(images, torch.zeros(3, 8, 8), 4, 0.0), torch.ones(2, 4))


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(model="dinosaur"), "Gaussian initial slots only"),
        (dict(model="dinosaur", slot_init="gaussian", vit_dim=15, vit_heads=2), "divisible"),
        (dict(model="dinosaur", slot_init="gaussian", mae_mask_ratio=1.0), "mae_mask_ratio"),
        (dict(model="video", slot_init="gaussian", clip_length=1), "clip_length"),
        (dict(model="video", slot_init="gaussian", slot_dim=30), "slot_dim divisible by 4"),
        (dict(model="dinosaur", slot_init="gaussian", slot_attention="slate"), "unknown slot_att"),
        (dict(model="pixel", slot_attention="videosaur"), "is for model dinosaur or video"),
    ],
)
def test_bad_vit_configs(kw, match):
    with pytest.raises(ValueError, match=match):
        SlotTrainConfig(**kw).check()


def test_a_missing_vit_checkpoint_is_reported(tmp_path):
    cfg = SlotTrainConfig(model="dinosaur", slot_init="gaussian", vit_checkpoint=str(tmp_path))
    with pytest.raises(FileNotFoundError, match="vit_checkpoint"):
        cfg.check()


def test_precision_is_checked():
    with pytest.raises(ValueError, match="auto, bf16, fp32"):
        SlotTrainConfig(precision="fp16").check()
    SlotTrainConfig(precision="fp32").check()


def test_the_utils_module_is_gone():
    with pytest.raises(ModuleNotFoundError):
        __import__("torchrl_oc.utils.slot_training")


def test_figure_leaves_the_matplotlib_backend_alone(tmp_path):
    import matplotlib

    from torchrl_oc.slot_training import save_slot_figure

    backend = matplotlib.get_backend()
    cfg = SlotTrainConfig(slot_dim=8, hidden=8, num_slots=3)
    frames = TensorDict(
        pixels=torch.randint(0, 256, (2, 3, 16, 16, 3), dtype=torch.uint8),
        segmentation=torch.randint(0, 3, (2, 3, 16, 16)),
        batch_size=[2, 3],
    )
    path = save_slot_figure(tmp_path / "f.png", build_slot_model(cfg, 16), frames, num=2)
    assert path.stat().st_size > 0 and matplotlib.get_backend() == backend


def test_given_features_replace_the_vits(pixels):
    """Known features (the machinery check) go through the same data, model and evaluation."""
    cfg = SlotTrainConfig(model="dinosaur", **VIT)
    model = build_slot_model(cfg, 16).eval()
    images = pixels.permute(0, 1, 4, 2, 3).float() / 255  # [E, T, 3, H, W]
    own = model.extractor(images)  # [E, T, N, F]
    data = prepare_training_data(model, pixels, torch.zeros(3, 16, 16), cfg, features=own + 1)
    assert torch.allclose(data["features"], own.flatten(0, 1) + 1)
    with torch.no_grad():
        a = model(images[0], generator=torch.Generator().manual_seed(0))
        b = model(None, features=own[0], generator=torch.Generator().manual_seed(0))
    assert torch.equal(a.masks, b.masks)
    m1, _ = slot_masks(model, images)
    m2, _ = slot_masks(model, images, features=own)
    m3, _ = slot_masks(model, images, features=own.flip(-1))  # (a shift: LayerNorm drops it)
    assert torch.allclose(m1, m2) and not torch.allclose(m1, m3)
    with pytest.raises(ValueError, match="features must be"):
        model(None, features=own[0, :, :8])
    with pytest.raises(ValueError, match="one \\[N, F\\] per image"):
        slot_masks(model, images, features=own[:1])
