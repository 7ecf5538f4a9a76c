"""SlotPermanence: held slots, their age and expiry, batches, and inside a slot-encoder env."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from torchrl_oc.modules import SlotAutoencoder, save_slot_model
from torchrl_oc.smorl import make_smorl_env
from torchrl_oc.transforms import SlotPermanence

RED, GREEN, BLUE, NONE = [1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [0, 0, 0]


def slots(what, present, seed=0):
    g = torch.Generator().manual_seed(seed)
    k = len(what)
    return TensorDict(
        {
            "what": torch.tensor(what),
            "where": torch.rand(k, 4, generator=g),
            "embedding": torch.rand(k, 5, generator=g),
            "mask": torch.rand(k, 2, 2, generator=g),
            "present": torch.tensor(present),
        },
        [k],
    )


def step(keep, prev, cur):
    return keep._step(TensorDict({"slots": prev}, []), TensorDict({"slots": cur}, []))["slots"]


def test_a_vanished_slot_is_held_unchanged_then_expires():
    keep = SlotPermanence(alpha=0.3, max_age=2)
    prev = slots([RED, GREEN, NONE, NONE], [True, True, False, False])
    prev["age"] = torch.zeros(4, dtype=torch.long)
    frames = []
    for seed in (1, 2, 3):  # green stays hidden; red moves to another slot position
        cur = slots([NONE, NONE, RED, NONE], [False, False, True, False], seed=seed)
        prev = step(keep, prev, cur)
        frames.append(prev)
    first, second, third = frames
    assert first["present"].tolist() == [True, False, True, False]
    assert first["age"].tolist() == [1, 0, 0, 0]
    for key in ("where", "what", "embedding", "mask"):  # green as it was at t, in a free slot
        assert torch.equal(first[key][0], slots([RED, GREEN, NONE, NONE], [1, 1, 0, 0])[key][1])
    assert torch.equal(second["where"][0], first["where"][0]) and second["age"][0] == 2
    assert third["present"].tolist() == [False, False, True, False]  # max_age 2: dropped
    assert third["age"].tolist() == [0, 0, 0, 0]


def test_a_slot_seen_again_is_not_held_twice():
    keep = SlotPermanence(alpha=0.3)
    prev = slots([RED, GREEN, NONE], [True, True, False])
    cur = slots([GREEN, NONE, [0.9, 0.1, 0.0]], [True, False, True], seed=1)  # red a bit off
    out = step(keep, prev, cur)
    assert out["present"].tolist() == [True, False, True]
    assert out["age"].tolist() == [0, 0, 0]
    assert torch.equal(out["where"], cur["where"])
    far = slots([GREEN, NONE, [0.5, 0.0, 0.5]], [True, False, True], seed=1)  # beyond alpha
    assert step(keep, prev, far)["age"].tolist() == [0, 1, 0]


def test_held_slots_fill_the_free_positions_only():
    keep = SlotPermanence(alpha=0.3)
    prev = slots([RED, GREEN, BLUE], [True, True, True])
    cur = slots([NONE, [0.5, 0.5, 0.5], [0.4, 0.6, 0.5]], [True, False, True], seed=1)
    out = step(keep, prev, cur)  # three lost, one free position: the first lost one is held
    assert out["present"].all() and out["age"].tolist() == [0, 1, 0]
    assert torch.equal(out["what"][1], prev["what"][0])


def test_batched_slots_match_one_at_a_time():
    keep = SlotPermanence(alpha=0.3, max_age=3)
    whats = [[RED, GREEN, NONE], [GREEN, BLUE, RED], [NONE, NONE, BLUE]]
    presents = [[True, True, False], [True, True, True], [False, False, True]]
    prev = torch.stack([slots(w, p, seed=i) for i, (w, p) in enumerate(zip(whats, presents))])
    prev["age"] = torch.tensor([[0, 2, 0], [0, 0, 3], [0, 0, 1]])
    cur = torch.stack(
        [slots([NONE, RED, NONE], [False, True, False], seed=10 + i) for i in range(3)]
    )
    batched = keep.hold(prev.unsqueeze(0), cur.unsqueeze(0))  # any batch shape: [1, 3, K]
    for i in range(3):
        assert (batched[0, i] == keep.hold(prev[i], cur[i])).all()
    # 0: green held (age 2 -> 3); 1: red seen, green and blue held; 2: blue held (1 -> 2)
    assert batched["age"][0].tolist() == [[3, 0, 0], [1, 0, 1], [2, 0, 0]]
    expired = prev.clone()
    expired["age"][0, 1] = 3  # at max_age: green is not held again
    assert keep.hold(expired[0], cur[0])["age"].tolist() == [0, 0, 0]


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="max_age"):
        SlotPermanence(max_age=0)
    with pytest.raises(ValueError, match="alpha"):
        SlotPermanence(alpha=0.0)
    keep = SlotPermanence()
    with pytest.raises(KeyError, match="after the slot encoder"):
        keep._step(TensorDict({}, []), TensorDict({}, []))
    with pytest.raises(RuntimeError, match="two consecutive steps"):
        keep(TensorDict({"slots": slots([RED], [True])}, []))


def test_inside_a_slot_encoder_env(tmp_path):
    torch.manual_seed(0)
    model = SlotAutoencoder.build(32, 3, slot_dim=8, hidden=8, broadcast_size=8)
    encoder = save_slot_model(tmp_path / "slots32.pt", model)
    env = make_smorl_env(
        1,
        representation="slots",
        encoder=encoder,
        slot_presence="area",
        max_episode_steps=4,
        slot_permanence=3,
        permanence_alpha=0.3,
    )
    assert isinstance(env.transform[1], SlotPermanence)
    check_env_specs(env)
    td = env.rollout(4)
    assert td["slots", "age"].shape == td["slots", "present"].shape
    assert (td["slots", "age"][0] == 0).all()  # reset: every slot seen now
    assert (td["next", "slots", "age"] <= 3).all()
    env.close()
    plain = make_smorl_env(1, representation="slots", encoder=encoder, max_episode_steps=4)
    assert len(plain.transform) == 1  # off by default
    plain.close()
