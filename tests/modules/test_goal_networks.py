"""Tests of torchrl_oc.modules.goal_networks."""

from __future__ import annotations

import pytest
import torch

from torchrl_oc.modules import GoalConditionedMLP, RunningNormalizer


def test_normalizer_matches_the_statistics_of_all_updates():
    norm = RunningNormalizer(4, eps=1e-3, clip=100.0)
    chunks = [torch.randn(50, 4) * torch.tensor([1.0, 2.0, 3.0, 4.0]) + 5 for _ in range(4)]
    for chunk in chunks:
        norm.update(chunk)
    data = torch.cat(chunks)
    assert torch.allclose(norm.mean, data.mean(0), atol=1e-5)
    assert torch.allclose(norm.std, data.std(0, unbiased=False), atol=1e-4)
    assert torch.allclose(norm(data).mean(0), torch.zeros(4), atol=1e-4)


def test_normalizer_clips_and_floors_the_std():
    norm = RunningNormalizer(2)
    norm.update(torch.tensor([[1.0, 0.0], [1.0, 10.0]]))  # first feature constant
    assert norm.std[0] == 0.01
    out = norm(torch.tensor([[2.0, 1000.0]]))
    assert out.tolist() == [[5.0, 5.0]]


def test_normalizer_state_is_saved():
    a, b = RunningNormalizer(3), RunningNormalizer(3)
    a.update(torch.randn(10, 3))
    b.load_state_dict(a.state_dict())
    x = torch.randn(4, 3)
    assert torch.equal(a(x), b(x))


def test_normalizer_errors():
    with pytest.raises(ValueError, match="size must be a positive int"):
        RunningNormalizer(0)
    norm = RunningNormalizer(3)
    with pytest.raises(ValueError, match="last dim of 3"):
        norm.update(torch.zeros(2, 4))
    with pytest.raises(ValueError, match="NaN or inf"):
        norm.update(torch.tensor([[0.0, float("nan"), 0.0]]))
    assert norm.count == 0


def test_goal_mlp_shapes_and_bounds():
    obs_norm, goal_norm = RunningNormalizer(6), RunningNormalizer(2)
    actor = GoalConditionedMLP(obs_norm, goal_norm, 3, tanh_output=True, action_scale=2.0)
    critic = GoalConditionedMLP(obs_norm, goal_norm, 1, action_dim=3)
    obs, goal = torch.randn(4, 5, 6) * 100, torch.randn(4, 5, 2)
    action = actor(obs, goal)
    assert action.shape == (4, 5, 3) and action.abs().max() <= 2.0
    assert critic(obs, goal, action).shape == (4, 5, 1)
    with pytest.raises(ValueError, match="pass the action"):
        critic(obs, goal)
