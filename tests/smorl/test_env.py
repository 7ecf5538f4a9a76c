"""make_smorl_env / make_slot_transform: ground truth, the slot encoder, and their errors."""

from __future__ import annotations

import pytest
import torch

from torchrl_oc.modules import SlotAutoencoder, save_slot_model
from torchrl_oc.smorl import make_slot_transform, make_smorl_env


@pytest.fixture(scope="module")
def encoder_32(tmp_path_factory):
    torch.manual_seed(0)
    model = SlotAutoencoder.build(32, 3, slot_dim=8, hidden=8, broadcast_size=8)
    return save_slot_model(tmp_path_factory.mktemp("enc") / "slots32.pt", model)


def test_slot_encoder_env_writes_the_same_slot_keys(encoder_32):
    env = make_smorl_env(1, representation="slots", encoder=encoder_32, max_episode_steps=3)
    td = env.rollout(2)
    assert td["pixels"].shape[-3:] == (32, 32, 3)  # rendered at the encoder's size
    for key in ("what", "where", "present", "embedding", "mask"):
        assert ("slots", key) in td.keys(True)
    assert td["slots", "present"].shape == (2, 3)
    env.close()


def test_slot_encoder_env_renders_the_encoder_scenes(tmp_path):
    model = SlotAutoencoder.build(32, 3, slot_dim=8, hidden=8, broadcast_size=8)
    rgba = [0.08, 0.08, 0.08, 1.0]
    path = save_slot_model(tmp_path / "s.pt", model, camera_zoom=1.25, robot_rgba=rgba)
    env = make_smorl_env(1, representation="slots", encoder=path, max_episode_steps=3)
    assert env.base_env.camera_zoom == 1.25 and env.base_env.robot_rgba == tuple(rgba)
    env.close()
    env = make_smorl_env(1, representation="slots", encoder=path, camera_zoom=1.0)
    assert env.base_env.camera_zoom == 1.0  # an explicit option wins
    env.close()


def test_slot_presence_sets_the_transform_rules(encoder_32):
    objects = make_slot_transform("slots", encoder_32)  # the default: objects
    assert (objects.present_masks, objects.background_spread) == ("hard", 0.4)
    area = make_slot_transform("slots", encoder_32, presence="area")
    assert (area.present_masks, area.background_spread) == ("soft", None)
    env = make_smorl_env(
        1, representation="slots", encoder=encoder_32, slot_presence="area", max_episode_steps=3
    )
    assert env.transform[0].background_spread is None
    td = env.rollout(2)
    slots = env.transform[0].encode(td["pixels"])
    assert torch.equal(td["slots", "present"], slots["present"])
    assert torch.equal(objects.encode(td["pixels"])["present"], objects._present(
        slots["mask"], slots["where"]))  # fmt: skip
    env.close()


def test_errors(encoder_32, tmp_path):
    with pytest.raises(
        ValueError, match="Unknown presence='soft'; choose one of 'objects', 'area'"
    ):
        make_slot_transform("slots", encoder_32, presence="soft")
    with pytest.raises(ValueError, match="trained on 32x32 images, but image_size=.64, 64. was"):
        make_smorl_env(1, representation="slots", encoder=encoder_32, image_size=64)
    with pytest.raises(ValueError, match="needs an encoder checkpoint"):
        make_slot_transform("slots")
    with pytest.raises(ValueError, match="does not exist"):
        make_slot_transform("slots", tmp_path / "nope.pt")
    with pytest.raises(ValueError, match="Unknown representation"):
        make_slot_transform("pixels")
