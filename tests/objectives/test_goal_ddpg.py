"""Tests of torchrl_oc.objectives.goal_ddpg.GoalDDPGLoss."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.modules import ValueOperator
from torchrl.objectives import DDPGLoss, SoftUpdate, ValueEstimators

from torchrl_oc.modules import GoalConditionedMLP, RunningNormalizer
from torchrl_oc.objectives import ClippedTD0Estimator, GoalDDPGLoss


def _nets(seed=0):
    torch.manual_seed(seed)
    obs_norm, goal_norm = RunningNormalizer(5), RunningNormalizer(3)
    actor = TensorDictModule(
        GoalConditionedMLP(obs_norm, goal_norm, 2, tanh_output=True, num_cells=16),
        in_keys=["observation", "desired_goal"],
        out_keys=["action"],
    )
    critic = ValueOperator(
        GoalConditionedMLP(obs_norm, goal_norm, 1, action_dim=2, num_cells=16),
        in_keys=["observation", "desired_goal", "action"],
    )
    return actor, critic, obs_norm


def _batch(n=64, reward=-1.0):
    flags = torch.zeros(n, 1, dtype=torch.bool)
    return TensorDict(
        {
            "observation": torch.randn(n, 5) * 4 + 2,
            "desired_goal": torch.randn(n, 3),
            "action": torch.rand(n, 2) * 2 - 1,
            "next": {
                "observation": torch.randn(n, 5) * 4 + 2,
                "desired_goal": torch.randn(n, 3),
                "reward": torch.full((n, 1), reward),
                "done": flags,
                "terminated": flags.clone(),
            },
        },
        [n],
    )


def test_target_is_clipped_and_equals_torchrl_inside_the_range():
    actor, critic, _ = _nets()
    with torch.no_grad():  # push the (target) critic's output far below the clip
        critic.module.mlp[-1].bias.fill_(-50.0)
    ours = GoalDDPGLoss(actor, critic, action_l2=0.0, target_clip=(-3.0, -0.5), delay_actor=True)
    ours.make_value_estimator(gamma=0.98)
    assert isinstance(ours.value_estimator, ClippedTD0Estimator)
    stock = DDPGLoss(actor, critic, delay_actor=True)
    stock.make_value_estimator(gamma=0.98)
    stock.load_state_dict(ours.state_dict())
    batch = _batch()
    t_ours, t_stock = ours(batch.clone())["target_value"], stock(batch.clone())["target_value"]
    assert torch.equal(t_ours, t_stock.clamp(-3.0, -0.5)) and (t_stock < -3.0).all()


def test_action_penalty_is_added_to_the_actor_loss():
    actor, critic, _ = _nets()
    loss = GoalDDPGLoss(actor, critic, action_l2=2.0, delay_actor=True)
    loss.make_value_estimator(gamma=0.98)
    batch = _batch()
    out = loss(batch.clone())
    action = actor(batch.clone())["action"]
    expected = 2.0 * action.pow(2).mean()
    assert torch.allclose(out["loss_action_l2"], expected)
    q = critic(actor(batch.clone()))["state_action_value"].mean()
    assert torch.allclose(out["loss_actor"], -q + expected, atol=1e-5)


def test_target_networks_see_the_current_normaliser():
    actor, critic, obs_norm = _nets()
    loss = GoalDDPGLoss(actor, critic, delay_actor=True, delay_value=True)
    loss.make_value_estimator(gamma=0.98)
    updater = SoftUpdate(loss, eps=0.95)
    obs_norm.update(torch.randn(500, 5) * 4 + 2)
    batch = _batch()
    loss(batch)  # forward syncs the buffers
    updater.step()
    for params in (loss.target_actor_network_params, loss.target_value_network_params):
        assert torch.equal(params["module", "observation_norm", "mean"], obs_norm.mean)
        assert torch.equal(params["module", "observation_norm", "std"], obs_norm.std)
    # parameters are left to the soft update: the target weights still differ after training
    online = loss.value_network_params["module", "mlp", "0", "weight"]
    target = loss.target_value_network_params["module", "mlp", "0", "weight"]
    with torch.no_grad():
        online.add_(1.0)
    loss(batch)
    assert not torch.equal(online, target)


def test_bad_arguments():
    actor, critic, _ = _nets()
    with pytest.raises(ValueError, match="action_l2 must be >= 0"):
        GoalDDPGLoss(actor, critic, action_l2=-1.0)
    with pytest.raises(ValueError, match="action_scale must be > 0"):
        GoalDDPGLoss(actor, critic, action_scale=0.0)
    loss = GoalDDPGLoss(actor, critic, target_clip=(-1.0, 0.0))
    with pytest.raises(ValueError, match="target_clip needs the TD\\(0\\) estimator"):
        loss.make_value_estimator(ValueEstimators.TDLambda, gamma=0.9, lmbda=0.9)
    with pytest.raises(ValueError, match="low < high"):
        ClippedTD0Estimator(clip=(0.0, -1.0), gamma=0.9, value_network=critic)


def test_actor_loss_takes_one_actor_pass_with_torchrls_loss_and_gradients():
    """The penalty reads the action of torchrl's actor-loss pass: same loss, same gradients."""
    actor, critic, obs_norm = _nets()
    obs_norm.update(torch.randn(200, 5) * 4 + 2)
    loss = GoalDDPGLoss(actor, critic, action_l2=1.5, action_scale=2.0, delay_actor=True)
    loss.make_value_estimator(gamma=0.98)
    batch = _batch()
    calls = []
    actor.register_forward_hook(lambda *_: calls.append(1))

    def grads(value):
        params = [p for p in loss.actor_network_params.values(True, True) if p.requires_grad]
        return torch.cat([g.flatten() for g in torch.autograd.grad(value, params)])

    ours, metadata = loss.loss_actor(batch.clone())
    assert len(calls) == 1
    calls.clear()
    # the reference: torchrl's actor loss, then the penalty from a second actor pass
    stock, _ = DDPGLoss.loss_actor(loss, batch.clone())
    td = batch.clone().select(*loss.actor_in_keys).detach()
    with loss.actor_network_params.to_module(actor, preserve_module_state=False):
        action = actor(td)["action"]
    penalty = 1.5 * (action / 2.0).pow(2).mean()
    assert len(calls) == 2
    torch.testing.assert_close(metadata["loss_action_l2"], penalty.detach())
    assert float(penalty.detach()) > 0
    torch.testing.assert_close(ours, stock + penalty)
    torch.testing.assert_close(grads(ours), grads(stock + penalty), rtol=1e-5, atol=1e-7)
