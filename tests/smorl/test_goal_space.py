"""GoalSpaceDensity and the imagined-goal env transform."""

from __future__ import annotations

import pytest
import torch
from torchrl.envs.utils import check_env_specs

from torchrl_oc.smorl import GoalSpaceDensity, MatchingReward, UniformGoalBox, make_smorl_env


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


def test_per_object_density_samples_each_object_where_it_has_been():
    # 3 objects in separate regions (x near 0, 1, 2); object 2 is absent half the time
    where = torch.rand(400, 3, 2) * 0.1 + torch.tensor([0.0, 1.0, 2.0])[:, None]
    what = torch.eye(3).expand(400, 3, 3)
    present = torch.ones(400, 3, dtype=torch.bool)
    present[::2, 2] = False
    density = GoalSpaceDensity(2, what_alpha=0.5).fit(where, present, what=what)
    assert density.group_size.tolist() == [400, 400, 200]
    ids = torch.tensor([0, 1, 2] * 300)
    g = torch.Generator().manual_seed(0)
    goals = density.sample(900, what=torch.eye(3)[ids], generator=g)
    for k in range(3):
        x = goals[ids == k, 0]
        assert x.min() > k - 0.1 and x.max() < k + 0.2, (k, x.min(), x.max())
    # an appearance matching nothing within alpha takes its nearest object's positions
    near_1 = density.sample(50, what=torch.tensor([[0.0, 2.0, 0.0]]).expand(50, 3))
    assert (near_1[:, 0] > 0.9).all() and (near_1[:, 0] < 1.2).all()
    # without what= it is the pooled density
    pooled = density.sample(3000, generator=torch.Generator().manual_seed(1))
    assert 0.3 < float((pooled[:, 0] < 0.5).float().mean()) < 0.5
    clone = GoalSpaceDensity(2, what_alpha=0.5)
    clone.load_state_dict(density.state_dict())
    assert torch.equal(clone.group_what, density.group_what)
    assert torch.equal(
        clone.sample(9, what=torch.eye(3)[ids[:9]], generator=torch.Generator().manual_seed(3)),
        density.sample(9, what=torch.eye(3)[ids[:9]], generator=torch.Generator().manual_seed(3)),
    )


def test_pooled_density_loads_a_state_dict_saved_before_the_groups():
    density = GoalSpaceDensity(2).fit(torch.rand(50, 3, 2))
    old = {k: v for k, v in density.state_dict().items() if not k.startswith("group_")}
    clone = GoalSpaceDensity(2)
    clone.load_state_dict(old)
    assert torch.equal(clone.points, density.points)
    with pytest.raises(RuntimeError, match="Missing key"):
        GoalSpaceDensity(2, what_alpha=0.5).load_state_dict(old)


def test_per_object_density_errors():
    with pytest.raises(ValueError, match="what_alpha must be a number > 0"):
        GoalSpaceDensity(2, what_alpha=0)
    with pytest.raises(ValueError, match="samples per object: fit it with what="):
        GoalSpaceDensity(2, what_alpha=0.5).fit(torch.rand(10, 3, 2))
    density = GoalSpaceDensity(2, what_alpha=0.5).fit(
        torch.rand(10, 3, 2), what=torch.eye(3).expand(10, 3, 3)
    )
    with pytest.raises(ValueError, match=r"what must be \[4, 3\]"):
        density.sample(4, what=torch.eye(3))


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


def test_uniform_goal_box_covers_the_box_and_refuses_other_positions():
    box = UniformGoalBox([1.175, 0.55], [1.425, 0.95])
    goals = box.sample(4000, generator=torch.Generator().manual_seed(0))
    assert ((goals >= box.low) & (goals <= box.high)).all()
    torch.testing.assert_close(goals.mean(0), torch.tensor([1.3, 0.75]), atol=0.01, rtol=0)
    torch.testing.assert_close(goals.std(0), box.mean_std()[1], atol=0.005, rtol=0)
    assert box.fit(torch.rand(10, 3, 2)) is box
    with pytest.raises(ValueError, match="ground-truth slots"):
        box.fit(torch.rand(10, 3, 4))  # learned slots' where: xy + spread
    with pytest.raises(ValueError, match="low < high"):
        UniformGoalBox([1.0, 1.0], [0.5, 2.0])


def test_imagined_goals_keep_their_distance_from_the_other_objects():
    """``goal_separation``: an imagined goal >= 0.125 m from every other present slot (the
    authors' goal packing); without it goals fall anywhere in the box."""
    box = UniformGoalBox([1.175, 0.55], [1.425, 0.95])
    nearest = {}
    for separation in (0.0, 0.125):
        env = make_smorl_env(3, max_episode_steps=2, density=box, goal_separation=separation)
        env.set_seed(0)
        gaps = []
        for _ in range(60):
            td = env.reset()
            slots, goal = td["slots"], td["goal"]
            own = (slots["what"] == goal["what"]).all(-1)
            gaps.append((slots["where"][~own] - goal["where"]).norm(dim=-1).min())
        nearest[separation] = torch.stack(gaps)
        env.close()
    assert (nearest[0.125] >= 0.125).all()
    assert (nearest[0.0] < 0.125).any()
    with pytest.raises(ValueError, match="min_separation"):
        make_smorl_env(1, density=box, goal_separation=-1.0)
