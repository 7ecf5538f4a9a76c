"""Tests of torchrl_oc.modules.dinosaur.Dinosaur (feature reconstruction on real env frames)."""

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from torchrl_oc.envs import make_env
from torchrl_oc.modules import Dinosaur, ViTFeatureExtractor, load_slot_model, save_slot_model
from torchrl_oc.objectives import FeatureReconstructionLoss
from torchrl_oc.transforms import SlotEncoderTransform, slot_what

SIZES = {"slot_dim": 16, "patch_size": 8, "vit_dim": 32, "vit_depth": 1, "vit_heads": 2}


@pytest.fixture(autouse=True)
def _one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _model(**kwargs):
    torch.manual_seed(0)
    return Dinosaur.build(32, 4, **{**SIZES, "decoder_hidden": (32, 32), **kwargs})


@pytest.fixture(scope="module")
def frames():
    env = make_env("MultiObjectRearrange", n_objects=3, from_pixels=True, image_size=32)
    env.set_seed(0)
    pixels = env.rollout(8)["pixels"]
    env.close()
    return pixels


@pytest.mark.parametrize("batch", [(), (2,), (2, 3)])
def test_shapes_and_masks_sum_to_one(batch):
    out = _model()(torch.rand(*batch, 3, 32, 32))
    assert out.recon_features.shape == out.features.shape == (*batch, 16, 32)
    assert out.masks.shape == out.attention.shape == (*batch, 4, 4, 4)
    assert out.slots.shape == (*batch, 4, 16)
    torch.testing.assert_close(out.masks.sum(-3), torch.ones(*batch, 4, 4))


def test_group_skips_the_decoder():
    model = _model()
    x, init = torch.rand(2, 3, 32, 32), torch.randn(2, 4, 16)
    slots, attention = model.group(x, init)
    out = model(x, init)
    torch.testing.assert_close(slots, out.slots)
    torch.testing.assert_close(attention, out.attention)


def test_trains_by_feature_reconstruction_with_the_vit_frozen(frames):
    model = _model()
    vit_before = {k: v.clone() for k, v in model.extractor.state_dict().items()}
    net = TensorDictModule(
        model,
        in_keys=["image"],
        out_keys=["recon_features", "masks", "slots", "attention", "features"],
    )
    loss_fn = FeatureReconstructionLoss(net)
    batch = TensorDict(image=frames.permute(0, 3, 1, 2).float() / 255, batch_size=[8])
    optim = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=1e-3)
    losses = []
    for _ in range(40):
        loss = loss_fn(batch)["loss_feature"]
        optim.zero_grad()
        loss.backward()
        optim.step()
        losses.append(loss.item())
    assert losses[-1] < 0.7 * losses[0]
    for k, v in model.extractor.state_dict().items():
        torch.testing.assert_close(v, vit_before[k])


def test_checkpoint_round_trip_holds_the_vit(tmp_path, frames):
    torch.manual_seed(3)
    vit = ViTFeatureExtractor.build(32, patch_size=8, embed_dim=32, depth=1, num_heads=2)
    torch.save(vit.vit.state_dict(), tmp_path / "vit.pt")
    model = _model(vit_checkpoint=tmp_path / "vit.pt").eval()
    x = frames.permute(0, 3, 1, 2).float() / 255
    torch.testing.assert_close(model.extractor(x), vit(x))
    path = save_slot_model(tmp_path / "dinosaur.pt", model)
    (tmp_path / "vit.pt").unlink()  # the slot checkpoint alone suffices
    loaded, meta = load_slot_model(path)
    assert meta["model"] == "Dinosaur" and "vit_checkpoint" not in meta["build_kwargs"]
    init = torch.randn(8, 4, 16)
    torch.testing.assert_close(loaded(x, init).recon_features, model(x, init).recon_features)


def test_in_the_slot_encoder_transform(tmp_path, frames):
    path = save_slot_model(tmp_path / "dinosaur.pt", _model())
    transform = SlotEncoderTransform.from_checkpoint(path, architecture="Dinosaur")
    slots = transform.encode(frames)
    assert slots.batch_size == (8, 4) and slots["mask"].shape == (8, 4, 4, 4)  # patch grid
    torch.testing.assert_close(slots["mask"].sum(1), torch.ones(8, 4, 4))
    pixels = frames.permute(0, 3, 1, 2).float() / 255
    torch.testing.assert_close(slots["what"], slot_what(slots["mask"], pixels, hard=True))
    with pytest.raises(ValueError, match="holds a Dinosaur but architecture='SlotAutoencoder'"):
        SlotEncoderTransform.from_checkpoint(path, architecture="SlotAutoencoder")


def test_videosaur_slot_attention_style_round_trips_through_a_checkpoint(tmp_path, frames):
    torch.manual_seed(5)
    model = _model(slot_attention_style="videosaur").eval()
    assert model.slot_attention.gru_state == "normed"
    loaded, meta = load_slot_model(save_slot_model(tmp_path / "dinosaur.pt", model))
    assert meta["build_kwargs"]["slot_attention_style"] == "videosaur"
    assert loaded.slot_attention.gru_state == "normed"
    x = frames.permute(0, 3, 1, 2).float() / 255
    init = torch.randn(8, 4, 16)
    torch.testing.assert_close(loaded(x, init).recon_features, model(x, init).recon_features)
