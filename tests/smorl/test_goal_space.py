"""GoalSpaceDensity and the imagined-goal env transform."""

from __future__ import annotations

import pytest
import torch
from torchrl.envs.utils import check_env_specs

from torchrl_oc.smorl import GoalSpaceDensity, MatchingReward, make_smorl_env


def test_density_fits_and_samples_reproducibly():
    where = torch.rand(500, 3, 2) * torch.tensor([0.3, 0.5]) + torch.tensor([1.15, 0.5])
    present = torch.ones(500, 3, dtype=torch.bool)
    present[:, 2] = False
    where[:, 2] = 100.0  # absent slots are not fitted
    density = GoalSpaceDensity(2, max_points=1000).fit(
        where, present, generator=torch.Generator().manual_seed(0)
    )
    assert density.points.shape == (1000, 2)
    s1 = density.sample(2000, generator=torch.Generator().manual_seed(1))
    s2 = density.sample(2000, generator=torch.Generator().manual_seed(1))
    assert torch.equal(s1, s2)
    assert (s1 >= torch.tensor([1.15, 0.5])).all() and (s1 <= torch.tensor([1.45, 1.0])).all()
    # the samples cover the data's box (not collapsed on a few points)
    assert s1.std(0).gt(torch.tensor([0.07, 0.12])).all()
    clone = GoalSpaceDensity(2)
    clone.load_state_dict(density.state_dict())
    assert torch.equal(
        clone.sample(5, generator=torch.Generator().manual_seed(3)),
        density.sample(5, generator=torch.Generator().manual_seed(3)),
    )


def test_density_errors():
    with pytest.raises(RuntimeError, match="before fit"):
        GoalSpaceDensity(2).sample(1)
    with pytest.raises(ValueError, match="at least 2 present positions"):
        GoalSpaceDensity(2).fit(torch.rand(1, 1, 2))
    with pytest.raises(ValueError, match="NaN or inf"):
        GoalSpaceDensity(2).fit(torch.full((3, 2, 2), float("nan")))


def test_env_imagines_one_goal_per_episode_and_rewards_eq7():
    density = GoalSpaceDensity(2).fit(torch.rand(200, 3, 2) * 0.3 + torch.tensor([1.15, 0.6]))
    env = make_smorl_env(
        2,
        max_episode_steps=5,
        density=density,
        reward=MatchingReward(slots_key="slots"),
        generator=torch.Generator().manual_seed(0),
    )
    check_env_specs(env)
    env.set_seed(0)
    td = env.rollout(15, break_when_any_done=False)  # three episodes
    goals = td["goal", "where"]
    for ep in range(3):
        assert (goals[5 * ep : 5 * ep + 5] == goals[5 * ep]).all()
        assert (td["goal", "what"][5 * ep : 5 * ep + 5] == td["goal", "what"][5 * ep]).all()
    assert not torch.equal(goals[0], goals[5])
    torch.testing.assert_close(td["next", "goal"], td["goal"])
    # goal what is one of the slots' identities; reward = -distance of that slot to the goal
    idx = td["goal", "what"].argmax(-1)
    assert td["goal", "what"].sum(-1).eq(1).all()
    where_next = td["next", "slots", "where"][torch.arange(15), idx]
    torch.testing.assert_close(td["next", "reward"].squeeze(-1), -(where_next - goals).norm(dim=-1))
    assert ((goals >= density.low) & (goals <= density.high)).all()
    env.close()
