"""Tests of torchrl_oc.data.her.HERReplayBuffer: each fix fails on stock torchrl 0.14.1."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import HERReplayBuffer as StockHER
from torchrl.data import LazyTensorStorage
from torchrl.envs.transforms import Transform

from torchrl_oc.data import GoalReachedReward, HERReplayBuffer


def _episodes(n_envs: int, steps: int, start: int = 0) -> TensorDict:
    """``[n_envs, steps]`` transitions; achieved goals encode (env, state index) exactly."""
    env = torch.arange(n_envs, dtype=torch.float32)[:, None, None].expand(n_envs, steps + 1, 1)
    t = torch.arange(start, start + steps + 1, dtype=torch.float32)[None, :, None]
    ag = torch.cat([env, t.expand(n_envs, steps + 1, 1), torch.zeros(n_envs, steps + 1, 1)], -1)
    flags = torch.zeros(n_envs, steps, 1, dtype=torch.bool)
    return TensorDict(
        {
            "observation": torch.randn(n_envs, steps, 4),
            "achieved_goal": ag[:, :-1],
            "desired_goal": torch.full((n_envs, steps, 3), 100.0),
            "action": torch.rand(n_envs, steps, 2),
            "next": {
                "achieved_goal": ag[:, 1:],
                "desired_goal": torch.full((n_envs, steps, 3), 100.0),
                "reward": -torch.ones(n_envs, steps, 1),
                "done": flags.clone(),
                "terminated": flags.clone(),
                "truncated": flags.clone(),
            },
        },
        [n_envs, steps],
    )


def _one_episode(steps: int) -> TensorDict:
    td = _episodes(1, steps)[0]
    td["next", "done"][-1] = True
    td["next", "truncated"][-1] = True
    return td


def test_wrap_around_crashes_stock_but_not_ours():
    def fill(rb):
        for _ in range(12):  # capacity 1000, extends of 100: wraps after 10
            rb.extend(_one_episode(100))
            rb.sample(32)

    stock = StockHER(GoalReachedReward(0.05), storage=LazyTensorStorage(1000), batch_size=32)
    with pytest.raises(RuntimeError, match="ambiguous"):
        fill(stock)
    ours = HERReplayBuffer(GoalReachedReward(0.05), storage=LazyTensorStorage(1000), batch_size=32)
    fill(ours)
    assert len(ours) == 1000


def _relabelled_goal_steps(rb, steps: int):
    """(sample step t, goal state index) for the relabelled part of many batches."""
    pairs = []
    for _ in range(20):
        batch = rb.sample(200)
        n_her = int(200 * rb.her_ratio)
        t = batch["achieved_goal"][:n_her, 1]
        goal_t = batch["desired_goal"][:n_her, 1]
        pairs.append(torch.stack([t, goal_t], -1))
    return torch.cat(pairs)


def test_future_goals_come_from_later_states():
    steps = 10
    kwargs = dict(her_ratio=1.0, batch_size=200)
    stock = StockHER(GoalReachedReward(0.05), storage=LazyTensorStorage(1000), **kwargs)
    ours = HERReplayBuffer(GoalReachedReward(0.05), storage=LazyTensorStorage(1000), **kwargs)
    for rb in (stock, ours):
        torch.manual_seed(0)
        rb.extend(_one_episode(steps))
    stock_pairs = _relabelled_goal_steps(stock, steps)
    # stock: the goal can be the state the transition starts from (state t itself)
    assert (stock_pairs[:, 1] <= stock_pairs[:, 0]).any()
    pairs = _relabelled_goal_steps(ours, steps)
    t, goal_t = pairs[:, 0], pairs[:, 1]
    assert (goal_t >= t + 1).all() and (goal_t <= steps).all()
    # uniform over t+1..T: the final state T is reachable from every t, t+1 too
    assert (goal_t == t + 1).any() and (goal_t == steps).any()
    # and the rewards are recomputed for the relabelled goal (goal = next state -> reward 0)
    batch = ours.sample(200)
    reached = (batch["desired_goal"] == batch["next", "achieved_goal"]).all(-1, keepdim=True)
    assert torch.equal(batch["next", "reward"] == 0, reached)


def test_several_envs_keep_their_episodes_apart():
    steps = 6
    kwargs = dict(her_ratio=1.0, batch_size=300)
    stock = StockHER(
        GoalReachedReward(0.05),
        achieved_goal_key=("next", "achieved_goal"),
        storage=LazyTensorStorage(1000),
        **kwargs,
    )
    ours = HERReplayBuffer(GoalReachedReward(0.05), storage=LazyTensorStorage(1000), **kwargs)
    data = _episodes(3, steps)  # 3 envs, episodes not finished at the batch end
    stock.extend(data.reshape(-1))
    ours.extend(data)
    assert not data["next", "done"].any()  # the caller's data is left as it was

    def crossed(rb):
        batch = rb.sample()
        return (batch["desired_goal"][:, 0] != batch["achieved_goal"][:, 0]).any()

    assert any(crossed(stock) for _ in range(10))  # goals from another env's data
    assert not any(crossed(ours) for _ in range(10))
    stored = ours.storage[:]
    assert stored["next", "done"].reshape(3, steps)[:, -1].all()
    assert stored["next", "truncated"].reshape(3, steps)[:, -1].all()
    assert not stored["next", "terminated"].any()  # bootstrapping is kept


class _RewardPlusTen(Transform):
    def __init__(self):
        super().__init__(in_keys=[("next", "reward")], out_keys=[("next", "reward")])

    def _apply_transform(self, reward):
        return reward + 10.0


def test_transforms_run_after_relabelling():
    def sampled_rewards(cls):
        rb = cls(
            GoalReachedReward(0.05),
            her_ratio=1.0,
            storage=LazyTensorStorage(100),
            batch_size=64,
            transform=_RewardPlusTen(),
        )
        rb.extend(_one_episode(10))
        return rb.sample()["next", "reward"]

    # stock: the relabelled reward (-1 / 0) overwrites the transformed one
    assert (sampled_rewards(StockHER) <= 0).all()
    ours = sampled_rewards(HERReplayBuffer)
    assert ((ours == 9.0) | (ours == 10.0)).all() and (ours == 10.0).any()


def test_extend_without_truncated_key_names_it():
    rb = HERReplayBuffer(GoalReachedReward(0.05), storage=LazyTensorStorage(100))
    data = _episodes(2, 3)
    del data["next", "truncated"]
    with pytest.raises(KeyError, match="truncated"):
        rb.extend(data)
    assert len(rb) == 0


def test_goal_reward_rejects_bad_threshold():
    with pytest.raises(ValueError, match="distance_threshold must be > 0"):
        GoalReachedReward(-0.1)
    with pytest.raises(TypeError, match="distance_threshold must be a number"):
        GoalReachedReward("0.05")


def test_goal_pool_relabels_its_share_after_hers():
    """her_ratio 0.5 and goal_pool_ratio 0.25 of a 200-batch: samples 0-99 get future goals,
    100-149 pool goals (with their reward recomputed), 150-199 keep the stored goal."""
    pool = torch.tensor([[7.0, 7.0, 0.0], [8.0, 8.0, 0.0]])
    rb = HERReplayBuffer(
        GoalReachedReward(0.05),
        her_ratio=0.5,
        goal_pool=pool,
        goal_pool_ratio=0.25,
        storage=LazyTensorStorage(100),
        batch_size=200,
        generator=torch.Generator().manual_seed(0),
    )
    rb.extend(_one_episode(10))
    batch = rb.sample()
    goal, reward = batch["desired_goal"], batch["next", "reward"]
    is_pool = (goal[:, None] == pool).all(-1).any(-1)
    assert is_pool[100:150].all() and not is_pool[:100].any() and not is_pool[150:].any()
    assert (batch["next", "desired_goal"][100:150] == goal[100:150]).all()
    assert (reward[100:150] == -1).all()  # the pool goals are far from every achieved goal
    assert (goal[150:] == 100.0).all() and (reward[150:] == -1).all()
    assert (goal[:100, 1] >= batch["achieved_goal"][:100, 1]).all()  # HER's future goals
    # both pool goals are drawn, and the draw follows the buffer's generator
    assert (goal[100:150, 0] == 7.0).any() and (goal[100:150, 0] == 8.0).any()


def test_goal_pool_refuses_bad_settings():
    with pytest.raises(ValueError, match=r"goal_pool_ratio must be in \[0, 1 - her_ratio\]"):
        HERReplayBuffer(GoalReachedReward(0.05), her_ratio=0.8, goal_pool_ratio=0.5,
                        goal_pool=torch.zeros(3, 3), storage=LazyTensorStorage(10))  # fmt: skip
    with pytest.raises(ValueError, match="needs a non-empty goal_pool"):
        HERReplayBuffer(GoalReachedReward(0.05), goal_pool_ratio=0.1, storage=LazyTensorStorage(10))
    rb = HERReplayBuffer(GoalReachedReward(0.05), her_ratio=0.5, goal_pool=torch.zeros(3, 2),
                         goal_pool_ratio=0.5, storage=LazyTensorStorage(100), batch_size=8)  # fmt: skip
    rb.extend(_one_episode(10))
    with pytest.raises(ValueError, match=r"goal_pool holds goals of shape \(2,\)"):
        rb.sample()
