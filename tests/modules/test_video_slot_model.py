"""Tests of torchrl_oc.modules.video_slot_model.VideoSlotModel on real env videos."""

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.envs import TransformedEnv

from torchrl_oc.envs import make_env
from torchrl_oc.modules import VideoSlotModel, load_slot_model, save_slot_model
from torchrl_oc.objectives import (
    CombinedLoss,
    FeatureReconstructionLoss,
    TemporalSimilarityLoss,
    temporal_similarity_targets,
)
from torchrl_oc.transforms import SlotEncoderTransform

SIZES = {"slot_dim": 16, "patch_size": 8, "vit_dim": 32, "vit_depth": 1, "vit_heads": 2}
OUT_KEYS = ["similarity_logits", "recon_features", "masks", "slots", "attention", "features"]


@pytest.fixture(autouse=True)
def _one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _model(**kwargs):
    torch.manual_seed(0)
    kwargs = {**SIZES, "num_heads": 2, "decoder_blocks": 1, "decoder_hidden": (32,), **kwargs}
    return VideoSlotModel.build(32, 4, **kwargs)


def _env():
    return make_env("MultiObjectRearrange", n_objects=2, from_pixels=True, image_size=32)


@pytest.fixture(scope="module")
def video():
    """Two clips of 4 frames of a random-action episode, [2, 4, 3, 32, 32] floats."""
    env = _env()
    env.set_seed(0)
    pixels = env.rollout(8)["pixels"]
    env.close()
    return (pixels.permute(0, 3, 1, 2).float() / 255).reshape(2, 4, 3, 32, 32)


@pytest.mark.parametrize("predictor", [True, False])
def test_forward_video_is_the_frame_recurrence(video, predictor):
    model = _model(predictor=predictor).eval()
    init = torch.randn(2, 4, 16)
    out = model.forward_video(video, init)
    assert out.similarity_logits.shape == (2, 4, 16, 16)
    assert out.recon_features.shape == out.features.shape == (2, 4, 16, 32)
    assert out.masks.shape == (2, 4, 4, 4, 4)
    torch.testing.assert_close(out.masks.sum(-3), torch.ones(2, 4, 4, 4))
    slots = init
    for t in range(4):
        step = model(video[:, t], slots)
        torch.testing.assert_close(out.slots[:, t], step.slots)
        torch.testing.assert_close(out.similarity_logits[:, t], step.similarity_logits)
        slots = model.predict_slots(step.slots)
    grouped, attention = model.group(video[:, 0], init)  # the transform's decoder-free path
    torch.testing.assert_close(grouped, out.slots[:, 0])
    torch.testing.assert_close(attention, out.attention[:, 0])
    if not predictor:
        torch.testing.assert_close(model.predict_slots(init), init)
    else:
        assert not torch.allclose(model.predict_slots(init), init)


def test_trains_with_similarity_and_feature_losses(video):
    model = _model()
    net = TensorDictModule(model.forward_video, in_keys=["video"], out_keys=OUT_KEYS)
    loss_fn = CombinedLoss(
        TemporalSimilarityLoss(temperature=0.1), FeatureReconstructionLoss(weight=0.1), model=net
    )
    batch = TensorDict(video=video, batch_size=[2])
    # the similarity loss is bounded below by the entropy of its targets: track the excess
    targets = temporal_similarity_targets(model.extractor(video), temperature=0.1)
    entropy = -torch.where(targets > 0, targets * targets.log(), 0.0).sum(-1).mean()
    optim = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=1e-3)
    history = []
    for _ in range(30):
        out = loss_fn(batch)
        loss = sum(out.values())
        optim.zero_grad()
        loss.backward()
        optim.step()
        history.append(out.detach())
    first, last = history[0], history[-1]
    assert (first["loss_similarity"] > entropy) and (last["loss_similarity"] > entropy)
    assert last["loss_similarity"] - entropy < 0.95 * (first["loss_similarity"] - entropy)
    assert last["loss_feature"] < 0.7 * first["loss_feature"]


def test_recurrent_transform_runs_the_predictor(tmp_path):
    path = save_slot_model(tmp_path / "video.pt", _model())
    loaded, meta = load_slot_model(path)
    assert meta["model"] == "VideoSlotModel" and loaded.predictor is not None
    env = TransformedEnv(_env(), SlotEncoderTransform.from_checkpoint(path, recurrent=True))
    td = env.rollout(3)
    env.close()
    pixels = td["next", "pixels"].permute(0, 3, 1, 2).float() / 255
    with torch.no_grad():
        expected = loaded(pixels, loaded.predict_slots(td["slots", "embedding"])).slots
    torch.testing.assert_close(td["next", "slots", "embedding"], expected)
    assert td["next", "slots", "mask"].shape == (3, 4, 4, 4)
