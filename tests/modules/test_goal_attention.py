"""GoalConditionedAttention and the slot-goal actor / critic: invariance, slot counts, losses."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded
from torchrl.objectives import DDPGLoss, SACLoss, TD3Loss

from torchrl_oc.modules import (
    ConcatenatedSlots,
    GoalConditionedAttention,
    SlotGoalActor,
    SlotGoalCritic,
    make_slot_goal_sac_actor,
    normal_param_extractor,
)


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _slots(batch, k, what=5, present=None, seed=0):
    g = torch.Generator().manual_seed(seed)
    present = torch.ones(*batch, k, dtype=torch.bool) if present is None else present
    return TensorDict(
        {
            "slots": TensorDict(
                {
                    "what": torch.randn(*batch, k, what, generator=g),
                    "where": torch.randn(*batch, k, 2, generator=g),
                    "present": present,
                },
                [*batch, k],
            ),
            "goal": TensorDict(
                {
                    "what": torch.randn(*batch, what, generator=g),
                    "where": torch.randn(*batch, 2, generator=g),
                },
                batch,
            ),
            "action": torch.rand(*batch, 2, generator=g) * 2 - 1,
        },
        batch,
    )


@pytest.mark.parametrize("learned", [0, 2])
def test_attention_is_invariant_to_slot_order(learned):
    torch.manual_seed(0)
    att = GoalConditionedAttention(7, num_heads=3, head_dim=8, num_learned_queries=learned)
    slots, goal = torch.randn(6, 5, 7), torch.randn(6, 7)
    present = torch.rand(6, 5) > 0.3
    out = att(slots, goal, present)
    for _ in range(3):
        perm = torch.randperm(5)
        torch.testing.assert_close(att(slots[:, perm], goal, present[:, perm]), out)
    # the output changes with the goal (the goal is the query)
    assert not torch.allclose(att(slots, goal + 1, present), out)


def test_attention_absent_slot_equals_removed_slot_and_any_count():
    torch.manual_seed(0)
    att = GoalConditionedAttention(7, num_heads=2, head_dim=4)
    slots, goal = torch.randn(3, 4, 7), torch.randn(3, 7)
    present = torch.tensor([[True, True, True, False]] * 3)
    torch.testing.assert_close(att(slots, goal, present), att(slots[:, :3], goal))
    # a padded slot with garbage values changes nothing
    slots2 = slots.clone()
    slots2[:, 3] = 1e4
    torch.testing.assert_close(att(slots2, goal, present), att(slots, goal, present))
    for k in (1, 2, 9):  # any number of slots at inference
        assert att(torch.randn(3, k, 7), goal).shape == (3, att.out_features)
    # no slot present: the attention part is zero and finite, the goal is passed through
    none = att(slots, goal, torch.zeros(3, 4, dtype=torch.bool))
    assert torch.isfinite(none).all()
    assert none[:, :-7].abs().max() == 0
    torch.testing.assert_close(none[:, -7:], goal)


def test_attention_gradients_are_finite_with_absent_slots():
    att = GoalConditionedAttention(7)
    slots, goal = torch.randn(4, 3, 7, requires_grad=True), torch.randn(4, 7)
    present = torch.tensor([[True, False, False], [False, False, False]] * 2)
    att(slots, goal, present).sum().backward()
    assert torch.isfinite(slots.grad).all()
    assert slots.grad[:, 1:].abs().max() == 0 and slots.grad[1].abs().max() == 0


@pytest.mark.parametrize("batch", [(), (4,), (2, 3)])
def test_actor_and_critic_any_batch_and_slot_count(batch):
    torch.manual_seed(0)
    actor, critic = SlotGoalActor(7, 2), SlotGoalCritic(7, 2)
    for k in (2, 5):
        td = _slots(batch, k)
        assert actor(td.clone())["action"].shape == (*batch, 2)
        assert critic(td.clone())["state_action_value"].shape == (*batch, 1)
    td = _slots(batch, 4)
    perm = torch.randperm(4)
    shuffled = td.clone()
    shuffled["slots"] = td["slots"][(..., perm)] if batch else td["slots"][perm]
    torch.testing.assert_close(
        critic(shuffled)["state_action_value"], critic(td.clone())["state_action_value"]
    )


def test_bad_input_errors():
    actor = SlotGoalActor(7, 2)
    td = _slots((3,), 4)
    del td["slots", "present"]
    with pytest.raises(ValueError, match=r"no \('slots', 'present'\).*padding mask"):
        actor(td)
    td = _slots((3,), 4)
    td["goal", "where"] = torch.zeros(3, 3)  # a goal slot of another size
    with pytest.raises(ValueError, match="goal slot .* has size 8 but the slots .* have size 7"):
        actor(td)
    td = _slots((3,), 4, what=6)  # slots of another size than the network's
    with pytest.raises(ValueError, match="slot_dim=7"):
        actor(td)
    with pytest.raises(ValueError, match="goal_dim=7"):
        GoalConditionedAttention(7)(torch.randn(2, 3, 7), torch.randn(2, 6))
    with pytest.raises(ValueError, match="action_key and a positive action_dim together"):
        SlotGoalCritic(7, 2, action_key=None)
    with pytest.raises(ValueError, match="num_heads must be an int >= 1"):
        GoalConditionedAttention(7, num_heads=0)


def _train(loss, td, steps=5):
    opt = torch.optim.Adam(loss.parameters(), lr=1e-2)
    before = [p.detach().clone() for p in loss.parameters()]
    for _ in range(steps):
        out = loss(td.clone())
        total = sum(v for k, v in out.items() if k.startswith("loss_"))
        opt.zero_grad()
        total.backward()
        opt.step()
    changed = [not torch.equal(a, b.detach()) for a, b in zip(before, loss.parameters())]
    return out, changed


def _transitions(batch=16):
    td = _slots((batch,), 4)
    nxt = _slots((batch,), 4, seed=1)
    td["next"] = TensorDict(
        {
            "slots": nxt["slots"],
            "goal": td["goal"].clone(),
            "reward": -torch.rand(batch, 1),
            "done": torch.zeros(batch, 1, dtype=torch.bool),
            "terminated": torch.zeros(batch, 1, dtype=torch.bool),
        },
        [batch],
    )
    return td


def test_torchrl_losses_take_the_networks_unchanged():
    torch.manual_seed(0)
    spec = Bounded(-1.0, 1.0, shape=(2,))
    td = _transitions()
    sac = SACLoss(make_slot_goal_sac_actor(7, spec), SlotGoalCritic(7, 2), action_spec=spec)
    out, changed = _train(sac, td)
    assert all(torch.isfinite(out[k]) for k in ("loss_actor", "loss_qvalue", "loss_alpha"))
    assert all(changed)  # every parameter (actor, both critics, alpha) learns
    td3 = TD3Loss(SlotGoalActor(7, 2), SlotGoalCritic(7, 2), action_spec=spec)
    out, changed = _train(td3, td)
    assert torch.isfinite(out["loss_qvalue"]) and any(changed)
    ddpg = DDPGLoss(SlotGoalActor(7, 2), SlotGoalCritic(7, 2))
    out, changed = _train(ddpg, td)
    assert torch.isfinite(out["loss_value"]) and all(changed)


def test_custom_keys():
    critic = SlotGoalCritic(
        4,
        2,
        slot_keys=[("obj", "feat")],
        present_key=("obj", "mask"),
        goal_keys=["g"],
        action_key="act",
        out_key="q",
    )
    td = TensorDict(
        {
            "obj": TensorDict(
                {"feat": torch.randn(3, 5, 4), "mask": torch.ones(3, 5, dtype=torch.bool)}, [3, 5]
            ),
            "g": torch.randn(3, 4),
            "act": torch.rand(3, 2),
        },
        [3],
    )
    assert critic(td)["q"].shape == (3, 1)
    assert critic.in_keys == [("obj", "feat"), ("obj", "mask"), "g", "act"]


@pytest.mark.parametrize("init_scale", [0.2, 1.0])
def test_sac_actor_starts_at_its_init_scale(init_scale):
    # a zero network output gives exactly init_scale; a fresh network is close to it
    loc, scale = normal_param_extractor(init_scale)(torch.zeros(5, 4))
    torch.testing.assert_close(scale, torch.full((5, 2), init_scale))
    actor = make_slot_goal_sac_actor(7, Bounded(-1.0, 1.0, shape=(2,)), init_scale=init_scale)
    td = TensorDict(
        {
            "slots": TensorDict(
                {
                    "what": torch.randn(64, 4, 5),
                    "where": torch.randn(64, 4, 2),
                    "present": torch.ones(64, 4, dtype=torch.bool),
                },
                [64, 4],
            ),
            "goal": {"what": torch.randn(64, 5), "where": torch.randn(64, 2)},
        },
        [64],
    )
    with torch.no_grad():
        median = float(actor(td)["scale"].median())
    assert init_scale / 2 < median < init_scale * 2
    with pytest.raises(ValueError, match="init_scale must be a finite number > 0"):
        normal_param_extractor(0.0)


def test_concatenated_slots_ablation_reads_slots_in_order():
    td = _slots((6,), 3, present=torch.tensor([[True, False, True]]).expand(6, 3))
    slots = torch.cat([td["slots", "what"], td["slots", "where"]], -1)
    goal = torch.cat([td["goal", "what"], td["goal", "where"]], -1)
    cat = ConcatenatedSlots(7, 3)
    out = cat(slots, goal, td["slots", "present"])
    expected = torch.cat([slots[:, 0], torch.zeros(6, 7), slots[:, 2], goal], -1)
    torch.testing.assert_close(out, expected)
    with pytest.raises(ValueError, match="built for 3 slots of size 7"):
        cat(slots[:, :2], goal)
    # in the networks: order matters (unlike the attention), and a fixed slot count is enforced
    critic = SlotGoalCritic(7, 2, num_slots=3)
    assert critic.attention.out_features == 3 * 7 + 7
    value = critic(td.clone())["state_action_value"]
    shuffled = td.clone()
    shuffled["slots"] = td["slots"][:, torch.tensor([2, 1, 0])]
    assert not torch.allclose(critic(shuffled)["state_action_value"], value)
    loss = SACLoss(
        make_slot_goal_sac_actor(7, Bounded(-1.0, 1.0, shape=(2,)), num_slots=3),
        critic,
        num_qvalue_nets=2,
    )
    td["next"] = td.select("slots", "goal").clone()
    td["next", "reward"] = torch.zeros(6, 1)
    td["next", "done"] = torch.zeros(6, 1, dtype=torch.bool)
    td["next", "terminated"] = torch.zeros(6, 1, dtype=torch.bool)
    out = loss(td)
    assert torch.isfinite(out["loss_qvalue"]) and torch.isfinite(out["loss_actor"])
    with pytest.raises(ValueError, match="fixed number of slots"):
        critic(_slots((6,), 4))
