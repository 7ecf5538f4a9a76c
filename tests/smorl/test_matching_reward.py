"""MatchingReward (SMORL eq. 7) on hand-computed cases."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict

from torchrl_oc.smorl import MatchingReward

EYE = torch.eye(4)


def _td(what, where, present, goal_what, goal_where):
    k = what.shape[-2]
    batch = what.shape[:-2]
    return TensorDict(
        {
            "goal": TensorDict({"what": goal_what, "where": goal_where}, batch),
            "next": {
                "slots": TensorDict({"what": what, "where": where, "present": present}, [*batch, k])
            },
        },
        batch,
    )


def test_hand_cases():
    where = torch.tensor([[0.0, 0.0], [0.3, 0.4], [1.0, 1.0], [0.01, 0.02]])
    present = torch.tensor([True, True, True, False])
    reward = MatchingReward(alpha=1.2, r_no_goal=-1.5, solved_threshold=0.05)
    # goal: object 1 at the origin -> matched slot 1, r = -0.5
    out = reward(_td(EYE, where, present, EYE[1], torch.zeros(2)))
    assert out["next", "reward"].item() == pytest.approx(-0.5)
    assert out["next", "goal_matched"].item() and not out["next", "goal_solved"].item()
    # goal: object 3, which is absent -> no match, r_no_goal
    out = reward(_td(EYE, where, present, EYE[3], torch.zeros(2)))
    assert out["next", "reward"].item() == -1.5 and not out["next", "goal_matched"].item()
    # an appearance close to slot 2 (within alpha) matches it; the goal is solved within 0.05
    near = EYE[2] + torch.tensor([0.0, 0.3, -0.3, 0.0])
    out = reward(_td(EYE, where, present, near, torch.tensor([1.03, 1.0])))
    assert out["next", "reward"].item() == pytest.approx(-0.03)
    assert out["next", "goal_solved"].item()
    # one-hot identities are sqrt(2) apart: over a smaller alpha nothing else ever matches
    far = (EYE[1] + EYE[2]) / 2 * 0  # the zero vector, distance 1 to every one-hot
    assert reward(_td(EYE, where, present, far, torch.zeros(2)))["next", "goal_matched"].item()
    strict = MatchingReward(alpha=0.5, r_no_goal=-0.75)
    out = strict(_td(EYE, where, present, far, torch.zeros(2)))
    assert out["next", "reward"].item() == -0.75


def test_batched_and_where_with_scale():
    torch.manual_seed(0)
    b, k = (3, 5), 4
    what = EYE.expand(*b, k, 4)
    where = torch.randn(*b, k, 3)  # xy + a scale, only xy is compared
    present = torch.ones(*b, k, dtype=torch.bool)
    goal_what = EYE[torch.randint(4, b)]
    goal_where = torch.randn(*b, 2)
    out = MatchingReward()(_td(what, where, present, goal_what, goal_where))
    idx = goal_what.argmax(-1)
    expected = -(
        where[..., :2].gather(-2, idx[..., None, None].expand(*b, 1, 2)).squeeze(-2) - goal_where
    ).norm(dim=-1)
    torch.testing.assert_close(out["next", "reward"].squeeze(-1), expected)
    assert out["next", "reward"].shape == (*b, 1)
    distance, matched, index = MatchingReward().match(what, where, present, goal_what, goal_where)
    assert torch.equal(index, idx) and matched.all()
    assert distance.max() < math.inf


def test_errors():
    with pytest.raises(ValueError, match="alpha must be a number > 0"):
        MatchingReward(alpha=0)
    td = _td(EYE, torch.zeros(4, 2), torch.ones(4, dtype=torch.bool), EYE[0], torch.zeros(2))
    del td["next", "slots", "present"]
    with pytest.raises(ValueError, match="no 'present' mask"):
        MatchingReward()(td)
    with pytest.raises(ValueError, match="goal's what has size 3"):
        MatchingReward().match(
            EYE, torch.zeros(4, 2), torch.ones(4, dtype=torch.bool), torch.zeros(3), torch.zeros(2)
        )
