"""SMORL relabelling: proportions, future goals only from matched steps of the same episode."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage

from torchrl_oc.smorl import (
    FUTURE,
    IMAGINED,
    ORIGINAL,
    GoalSpaceDensity,
    MatchingReward,
    SMORLRelabeler,
    SMORLReplayBuffer,
)

K, T = 3, 10


def _episodes(n_episodes, absent_steps=()):
    """Slot k at x = 100 k + global step index; slot 1 absent at the given in-episode steps."""
    n = n_episodes * T
    step = torch.arange(n)

    def slots(offset):
        x = (torch.arange(K) * 100.0)[None] + (step + offset).float()[:, None]
        where = torch.stack([x, torch.zeros_like(x)], -1)
        present = torch.ones(n, K, dtype=torch.bool)
        for s in absent_steps:  # in-episode step of the state (0 .. T)
            present[((step + offset) % T == s) if offset == 0 else (step % T + 1 == s), 1] = False
        return TensorDict(
            {"what": torch.eye(K).expand(n, K, K), "where": where, "present": present}, [n, K]
        )

    goal = TensorDict(
        {"what": torch.eye(K)[[1]].expand(n, K), "where": torch.full((n, 2), -5.0)}, [n]
    )
    return TensorDict(
        {
            "slots": slots(0),
            "goal": goal,
            "action": torch.zeros(n, 2),
            "next": {
                "slots": slots(1),
                "goal": goal.clone(),
                "reward": torch.zeros(n, 1),
                "done": (step % T == T - 1)[:, None],
            },
        },
        [n],
    )


def _density():
    data = torch.rand(100, K, 2, generator=torch.Generator().manual_seed(0)) - 10.0
    return GoalSpaceDensity(2).fit(data)  # imagined goals lie in [-10, -9]


def test_proportions_are_exact():
    data = _episodes(20)
    relabel = SMORLRelabeler(MatchingReward(), _density(), max_episode_steps=T)
    index = torch.randint(len(data), (200,), generator=torch.Generator().manual_seed(0))
    out = relabel(data[index].clone(), index, data, generator=torch.Generator().manual_seed(1))
    assert out["goal_source"].bincount(minlength=3).tolist() == [20, 100, 80]
    src = out["goal_source"]
    assert (out["goal", "where"][src == ORIGINAL] == -5.0).all()
    imagined = out["goal", "where"][src == IMAGINED]
    assert ((imagined >= -10) & (imagined <= -9)).all()
    future = out["goal", "where"][src == FUTURE]
    assert (future[:, 0] >= 100).all()  # slot 1 (x = 100 + step): the goal object's position
    torch.testing.assert_close(out["next", "goal"], out["goal"])
    # rewards recomputed with eq. (7): -|next x of slot 1 - goal x|
    next_x = out["next", "slots", "where"][:, 1, 0]
    torch.testing.assert_close(
        out["next", "reward"].squeeze(-1),
        -(out["goal", "where"] - torch.stack([next_x, torch.zeros_like(next_x)], -1)).norm(dim=-1),
    )
    other = SMORLRelabeler(
        MatchingReward(), _density(), proportions=(0.25, 0.25, 0.5), max_episode_steps=T
    )
    out = other(data[index[:12]].clone(), index[:12], data)
    assert out["goal_source"].bincount(minlength=3).tolist() == [3, 3, 6]


def test_future_goals_stay_in_the_episode_after_the_step_and_matched():
    absent = (3, 4, 8)  # the goal object is not detected in these states
    data = _episodes(10, absent_steps=absent)
    relabel = SMORLRelabeler(
        MatchingReward(), _density(), proportions=(0, 0, 1), max_episode_steps=T
    )
    index = torch.arange(len(data)).repeat(20)
    out = relabel(data[index].clone(), index, data, generator=torch.Generator().manual_seed(0))
    fut = out["goal_source"] == FUTURE
    x = out["goal", "where"][fut, 0] - 100  # the global index of the goal state
    t = index[fut]
    episode_end = (t // T + 1) * T
    assert ((x >= t + 1) & (x <= episode_end)).all()  # states t + 1 .. T of the same episode
    in_episode = (x - (t // T) * T).long()
    assert not torch.isin(in_episode, torch.tensor(absent)).any()  # only matched steps
    # every allowed future state is drawn somewhere
    assert set(in_episode.tolist()) == {1, 2, 5, 6, 7, 9, 10}
    # a transition whose future never shows the object gets an imagined goal
    never = _episodes(2, absent_steps=range(T + 1))
    out = relabel(never[:4].clone(), torch.arange(4), never)
    assert (out["goal_source"] == IMAGINED).all()


def test_replay_buffer_relabels_reproducibly_and_errors():
    def make():
        rb = SMORLReplayBuffer(
            SMORLRelabeler(MatchingReward(), _density(), max_episode_steps=T),
            storage=LazyTensorStorage(1000),
            batch_size=50,
            generator=torch.Generator().manual_seed(0),
        )
        rb.extend(_episodes(10).reshape(2, 5 * T))  # a [N, T] batch, row by row
        return rb

    a, b = make().sample(), make().sample()
    assert torch.equal(a["goal", "where"], b["goal", "where"])
    assert a["goal_source"].bincount(minlength=3).tolist() == [5, 25, 20]
    with pytest.raises(ValueError, match="summing to 1"):
        SMORLRelabeler(MatchingReward(), _density(), proportions=(0.5, 0.5, 0.5))
    with pytest.raises(ValueError, match="max_episode_steps must be >= 1"):
        SMORLRelabeler(MatchingReward(), _density(), max_episode_steps=0)
