"""SlotEntities: matching slots through time, held entities, batches, the re-identification
check, and inside a real slot-encoder env."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import Compose, TransformedEnv
from torchrl.envs.utils import check_env_specs

from torchrl_oc.envs import make_env
from torchrl_oc.smorl import SLOT_PRESENCE
from torchrl_oc.transforms import SlotEncoderTransform, SlotEntities, entity_observation

ROOT = Path(__file__).resolve().parents[2]
ENCODER = ROOT / "benchmarks" / "results" / "slots" / "slots.pt"
RED, GREEN, BLUE, GREY = [0.9, 0.1, 0.1], [0.1, 0.8, 0.1], [0.1, 0.1, 0.9], [0.5, 0.5, 0.5]


def slots(what, xy, present):
    k = len(what)
    where = torch.cat((torch.tensor(xy, dtype=torch.float32), torch.full((k, 2), 0.05)), -1)
    return TensorDict(
        {
            "what": torch.tensor(what),
            "where": where,
            "present": torch.tensor(present),
            "embedding": torch.arange(k * 3, dtype=torch.float32).reshape(k, 3),
        },
        [k],
    )


def test_identities_follow_the_objects_when_the_slot_order_changes():
    ent = SlotEntities(num_entities=3)
    t0 = slots([RED, GREY, GREEN], [[0.1, 0.1], [0, 0], [0.5, 0.5]], [True, False, True])
    t1 = slots([GREEN, RED, GREY], [[0.6, 0.5], [0.2, 0.1], [0, 0]], [True, True, False])
    e0 = ent.track(None, t0)
    e1 = ent.track(e0, t1)
    assert e0["slot"].tolist() == [0, 2, -1]  # background slot 1 is dropped
    assert e1["slot"].tolist() == [1, 0, -1]  # red is still entity 0, green entity 1
    assert torch.allclose(e1["state"][0], torch.tensor([0.2, 0.1]))
    assert torch.allclose(e1["state"][1], torch.tensor([0.6, 0.5]))
    assert e1["present"].tolist() == [True, True, False]
    assert ent.reid_rate == 1.0


def test_a_new_object_takes_a_free_position_and_state_features_are_appended():
    ent = SlotEntities(num_entities=3, where_dims=4, include_what=True, include_embedding=True)
    e0 = ent.track(None, slots([RED, GREY], [[0.1, 0.1], [0, 0]], [True, False]))
    e1 = ent.track(e0, slots([BLUE, RED], [[0.3, 0.3], [0.1, 0.1]], [True, True]))
    assert e1["slot"].tolist() == [1, 0, -1]
    assert e1["state"].shape == (3, 4 + 3 + 3)
    assert torch.allclose(e1["state"][1, 4:7], torch.tensor(BLUE))
    assert torch.allclose(e1["state"][1, 7:], torch.tensor([0.0, 1.0, 2.0]))  # slot 0's embedding
    assert ent.reid_rate == 0.5  # blue is new: one of two slots re-identified


def test_an_unseen_entity_is_held_then_dropped():
    ent = SlotEntities(num_entities=2, max_age=2)
    prev = ent.track(None, slots([RED, GREEN], [[0.1, 0.1], [0.5, 0.5]], [True, True]))
    hidden = slots([RED, GREY], [[0.2, 0.1], [0, 0]], [True, False])  # green hidden
    ages, present, seen = [], [], []
    for _ in range(3):
        prev = ent.track(prev, hidden)
        ages.append(prev["age"].tolist())
        present.append(prev["present"].tolist())
        seen.append(prev["seen"].tolist())
    assert ages == [[0, 1], [0, 2], [0, 0]]
    assert present == [[True, True], [True, True], [True, False]]
    assert seen == [[True, False], [True, False], [True, False]]
    held = ent.track(ent.track(None, slots([RED, GREEN], [[0.1, 0.1], [0.5, 0.5]], [1, 1])), hidden)
    assert torch.allclose(held["state"][1], torch.tensor([0.5, 0.5]))  # as last seen


def test_an_occluded_entity_follows_its_occluder():
    """The gripper (grey) pushes the red puck and covers it: red moves with it, then is re-seen."""
    grip = [[0.0, 0.0], [0.1, 0.0], [0.2, 0.0], [0.3, 0.0], [0.4, 0.0]]
    red = [[0.08, 0.02], None, None, [0.38, 0.02], None]
    frames = []
    for g, r in zip(grip, red):
        xy = [g, r if r is not None else [0.0, 0.0], [0.9, 0.9]]
        frames.append(slots([GREY, RED, GREEN], xy, [True, r is not None, True]))
    for occluded, expected in (
        ("follow", [[0.08, 0.02], [0.18, 0.02], [0.28, 0.02], [0.38, 0.02], [0.48, 0.02]]),
        ("hold", [[0.08, 0.02]] * 3 + [[0.38, 0.02]] * 2),
    ):
        ent = SlotEntities(num_entities=3, max_age=3, occluded=occluded)
        prev, states, anchors = None, [], []
        for frame in frames:
            prev = ent.track(prev, frame)
            states.append(prev["state"][1].tolist())
            if occluded == "follow":
                anchors.append(prev["anchor"][1].item())
                assert prev["offset"].shape == (3, 2)
            else:
                assert "anchor" not in prev.keys()
        assert torch.allclose(torch.tensor(states), torch.tensor(expected), atol=1e-6), occluded
        if occluded == "follow":
            # red follows entity 0 (the gripper, 0.08 away), not green (far); -1 once seen again
            assert anchors == [-1, 0, 0, -1, 0]


def test_an_entity_without_an_occluder_nearby_is_held():
    ent = SlotEntities(num_entities=2, max_age=3, occluded="follow", follow_radius=0.05)
    prev = ent.track(None, slots([GREY, RED], [[0.0, 0.0], [0.3, 0.0]], [True, True]))
    for x in (0.1, 0.2):
        prev = ent.track(prev, slots([GREY, RED], [[x, 0.0], [0.0, 0.0]], [True, False]))
    assert prev["anchor"].tolist() == [-1, -1]
    assert torch.allclose(prev["state"][1], torch.tensor([0.3, 0.0]))  # as last seen


def test_follow_in_an_env_keeps_its_specs(one_thread):
    encoder = SlotEncoderTransform.from_checkpoint(ENCODER, **SLOT_PRESENCE["objects"])
    meta = encoder.checkpoint_metadata
    base = make_env(
        "MultiObjectRearrange", n_objects=1, mode="push", action_mode="xy", from_pixels=True,
        goal_pixels=False, camera_zoom=meta["camera_zoom"], robot_rgba=meta["robot_rgba"],
        max_episode_steps=4,
    )  # fmt: skip
    entities = SlotEntities(num_entities=3, max_age=3, occluded="follow", min_reid_rate=0.0)
    env = TransformedEnv(base, Compose(encoder, entities))
    check_env_specs(env, seed=0)
    with torch.no_grad():
        td = env.rollout(4)
    env.close()
    assert td["next", "entities", "anchor"].shape == (4, 3)
    assert td["next", "entities", "offset"].shape == (4, 3, 2)


def test_an_occluded_entity_follows_the_anchor_point_not_a_passing_slot():
    """With anchor_key (the gripper's sensed image position), red hidden next to the gripper
    moves with it; green, hidden by the arm's slot far from the gripper, stays put."""
    hand = torch.tensor([[0.0, 0.0], [0.1, 0.0], [0.2, 0.0], [0.3, 0.0]])
    arm = [[0.6, 0.6], [0.7, 0.6], [0.8, 0.6], [0.9, 0.6]]  # the arm's slot, over green
    red = [[0.05, 0.02], None, None, None]
    green = [[0.62, 0.6], None, None, None]
    frames = []
    for a, r, g in zip(arm, red, green):
        xy = [a, r or [0.0, 0.0], g or [0.0, 0.0]]
        frames.append(slots([GREY, RED, GREEN], xy, [True, r is not None, g is not None]))
    traj = TensorDict({"slots": torch.stack(frames), "hand": hand}, [4])
    ent = SlotEntities(num_entities=3, max_age=3, occluded="follow", anchor_key="hand")
    out = ent(traj)["entities"]
    expected_red = hand + torch.tensor([0.05, 0.02])
    torch.testing.assert_close(out["state"][:, 1], expected_red)
    torch.testing.assert_close(out["state"][:, 2], torch.tensor([[0.62, 0.6]] * 4))  # held
    assert out["anchor"][:, 1].tolist() == [-1, 0, 0, 0]  # 0: the anchor point
    assert out["anchor"][:, 2].tolist() == [-1, -1, -1, -1]  # 0.62 from the gripper
    # without the anchor point, green moves with the arm's slot (the nearest entity)
    nearest = SlotEntities(num_entities=3, max_age=3, occluded="follow")(traj)["entities"]
    assert nearest["state"][3, 2, 0] > 0.9
    # step by step (as in an env) gives the same states as the offline pass
    prev = None
    for t, frame in enumerate(frames):
        args = () if prev is None else (hand[t - 1], hand[t])
        prev = ent.track(prev, frame, *args)
        torch.testing.assert_close(prev["state"], out["state"][t])


def test_the_anchor_point_needs_follow_and_its_key():
    with pytest.raises(ValueError, match="needs occluded='follow'"):
        SlotEntities(max_age=2, anchor_key="hand")
    ent = SlotEntities(num_entities=2, max_age=2, occluded="follow", anchor_key="hand")
    traj = TensorDict({"slots": torch.stack([slots([RED], [[0, 0]], [True])] * 2)}, [2])
    with pytest.raises(KeyError, match="anchor_key 'hand' not found"):
        ent(traj)


def test_follow_the_gripper_in_an_env(one_thread):
    encoder = SlotEncoderTransform.from_checkpoint(ENCODER, **SLOT_PRESENCE["objects"])
    meta = encoder.checkpoint_metadata
    kwargs = dict(
        n_objects=1, mode="push", action_mode="xy", from_pixels=True, goal_pixels=False,
        camera_zoom=meta["camera_zoom"], robot_rgba=meta["robot_rgba"], max_episode_steps=4,
    )  # fmt: skip
    entities = SlotEntities(
        num_entities=3, max_age=3, occluded="follow", anchor_key="hand_where", min_reid_rate=0.0
    )
    without = make_env("MultiObjectRearrange", **kwargs)
    spec = TransformedEnv(without, encoder.clone()).observation_spec.clone()
    with pytest.raises(KeyError, match="anchor_key 'hand_where' is not in the observation spec"):
        entities.clone().transform_observation_spec(spec)
    without.close()
    env = TransformedEnv(
        make_env("MultiObjectRearrange", hand_where=True, **kwargs), Compose(encoder, entities)
    )
    check_env_specs(env, seed=0)
    with torch.no_grad():
        td = env.rollout(4)
    env.close()
    assert td["next", "hand_where"].shape == (4, 2)
    assert td["next", "entities", "anchor"].shape == (4, 3)


def test_entity_observation_zeroes_absent_entities():
    ent = SlotEntities(num_entities=3, max_age=1)
    e0 = ent.track(None, slots([RED, GREEN], [[0.1, 0.2], [0.5, 0.5]], [True, True]))
    e1 = ent.track(e0, slots([RED, GREY], [[0.1, 0.3], [0, 0]], [True, False]))
    obs = entity_observation(e1["state"], e1["present"], e1["age"], 1).reshape(3, 5)
    assert obs.tolist()[0] == pytest.approx([1.0, 1.0, 0.0, 0.1, 0.3])
    assert obs.tolist()[1] == pytest.approx([1.0, 0.0, 0.5, 0.5, 0.5])  # held: seen 0, age 1/2
    assert obs[2].abs().sum() == 0


def test_any_batch_shape_matches_the_unbatched_tracking():
    g = torch.Generator().manual_seed(0)
    colours = torch.tensor([RED, GREEN, BLUE, GREY])

    def frame():
        perm = torch.stack([torch.randperm(4, generator=g) for _ in range(6)]).reshape(2, 3, 4)
        xy = torch.rand(2, 3, 4, 2, generator=g)
        where = torch.cat((xy, torch.full((2, 3, 4, 2), 0.05)), -1)
        return TensorDict({"what": colours[perm], "where": where, "present": perm != 3}, [2, 3, 4])

    ent = SlotEntities(num_entities=4)
    f0, f1 = frame(), frame()
    batched = ent.track(ent.track(None, f0), f1)
    for i in range(2):
        for j in range(3):
            single = ent.track(ent.track(None, f0[i, j]), f1[i, j])
            assert (single == batched[i, j]).all()
    # the same object keeps its entity: what is unchanged along the track
    assert torch.equal(batched["what"], ent.track(None, f0)["what"])


def test_forward_tracks_trajectories_and_restarts_after_done():
    ent = SlotEntities(num_entities=2)
    frames = [
        slots([RED, GREEN], [[0.1, 0.1], [0.5, 0.5]], [True, True]),
        slots([GREEN, RED], [[0.5, 0.6], [0.1, 0.2]], [True, True]),
        slots([GREEN, RED], [[0.5, 0.7], [0.1, 0.3]], [True, True]),
    ]
    stacked = torch.stack(frames)
    traj = TensorDict({"slots": stacked[:2], "next": {"slots": stacked[1:]}}, [2])
    traj["next", "done"] = torch.tensor([[False], [False]])
    out = ent(traj.clone())
    assert out["entities", "slot"].tolist() == [[0, 1], [1, 0]]
    assert out["next", "entities", "slot"].tolist() == [[1, 0], [1, 0]]
    # the root entities of t + 1 are the next entities of t
    assert torch.equal(out["entities", "state"][1], out["next", "entities", "state"][0])
    traj["next", "done"] = torch.tensor([[True], [False]])
    out = ent(traj.clone())
    assert out["entities", "slot"].tolist() == [[0, 1], [0, 1]]  # a new episode starts anew
    assert out["entity_observation"].shape == (2, 2 * 5)


def test_a_model_whose_slots_do_not_match_across_time_is_reported():
    g = torch.Generator().manual_seed(0)

    def random_frame():
        return TensorDict(
            {
                "what": torch.rand(4, 3, generator=g),
                "where": torch.rand(4, 4, generator=g),
                "present": torch.ones(4, dtype=torch.bool),
            },
            [4],
        )

    ent = SlotEntities(num_entities=8, reid_check_after=20, alpha=0.1)
    prev = ent.track(None, random_frame())
    with pytest.warns(UserWarning, match=r"only \d+\.\d% of \d+ object slots re-identified"):
        for _ in range(10):
            prev = ent.track(prev, random_frame())
    assert ent.reid_rate < 0.9
    strict = SlotEntities(num_entities=8, reid_check_after=20, alpha=0.1, on_low_reid="raise")
    prev = strict.track(None, random_frame())
    with pytest.raises(RuntimeError, match="re-identified"):
        for _ in range(10):
            prev = strict.track(prev, random_frame())


def test_bad_input_is_rejected():
    with pytest.raises(ValueError, match="max_age"):
        SlotEntities(max_age=-1)
    with pytest.raises(ValueError, match="where_dims"):
        SlotEntities(where_dims=5)
    with pytest.raises(ValueError, match="occluded must be"):
        SlotEntities(occluded="guess")
    with pytest.raises(ValueError, match="max_age=0 holds none"):
        SlotEntities(occluded="follow")
    with pytest.raises(KeyError, match="after the slot encoder"):
        SlotEntities()(TensorDict({"pixels": torch.zeros(2, 3)}, [2]))
    with pytest.raises(ValueError, match=r"trajectories \[\*B, T\]"):
        SlotEntities()(TensorDict({"slots": slots([RED], [[0, 0]], [True])}, []))


@pytest.fixture
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_in_a_slot_encoder_env_specs_hold_and_identities_persist(one_thread):
    encoder = SlotEncoderTransform.from_checkpoint(ENCODER, **SLOT_PRESENCE["objects"])
    meta = encoder.checkpoint_metadata
    base = make_env(
        "MultiObjectRearrange",
        n_objects=2,
        mode="push",
        action_mode="xy",
        from_pixels=True,
        goal_pixels=False,
        camera_zoom=meta["camera_zoom"],
        robot_rgba=meta["robot_rgba"],
        max_episode_steps=6,
    )
    entities = SlotEntities(num_entities=5, max_age=3, min_reid_rate=0.0)
    env = TransformedEnv(base, Compose(encoder, entities))
    check_env_specs(env, seed=0)
    entities.reset_reid_stats()
    with torch.no_grad():
        td = env.rollout(6)
    env.close()
    ents = td["next", "entities"]
    assert ents.shape == (6, 5)
    assert td["entity_observation"].shape == (6, 5 * (3 + 2))
    # the pucks and the arm: three object entities, each keeping its colour along the episode
    assert (td["entities", "present"].sum(-1) == 3).all()
    first = td["entities", "what"][0]
    assert torch.allclose(ents["what"][:, :3], first[:3].expand(6, 3, 3), atol=0.15)
    assert torch.equal(td["entities", "state"][1:], ents["state"][:-1])
    assert entities.reid_rate == 1.0


def test_a_partial_reset_keeps_the_other_entries_entities():
    ent = SlotEntities(num_entities=2, max_age=2)
    both = torch.stack([slots([RED, GREEN], [[0.1, 0.1], [0.5, 0.5]], [True, True])] * 2)
    state = TensorDict({"slots": both}, [2])
    state = ent._reset(None, state)
    swapped = torch.stack([slots([GREEN, RED], [[0.5, 0.5], [0.1, 0.1]], [True, True])] * 2)
    stepped = ent._step(state, TensorDict({"slots": swapped}, [2]))
    stepped["_reset"] = torch.tensor([[True], [False]])
    out = ent._reset(stepped, TensorDict({"slots": swapped}, [2]))
    assert out["entities", "slot"].tolist() == [[0, 1], [1, 0]]  # entry 0 restarts, 1 goes on
