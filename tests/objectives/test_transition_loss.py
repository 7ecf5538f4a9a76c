"""Tests for torchrl_oc.objectives.transition.TransitionModelLoss."""

import math

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn

from torchrl_oc.modules.transition_model import GaussianTransitionModel
from torchrl_oc.objectives.transition import TransitionModelLoss


@pytest.fixture
def one_thread():
    """Tiny models train faster on one intra-op thread (and do not stall on a busy shared CPU)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _batch(n=32, obs_dim=6, act_dim=2, target_dim=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            "observation": torch.randn(n, obs_dim, generator=g),
            "action": torch.rand(n, act_dim, generator=g) * 2 - 1,
            "achieved_goal": torch.randn(n, target_dim, generator=g),
            "next": {"achieved_goal": torch.randn(n, target_dim, generator=g)},
        },
        [n],
    )


def _hand_nll(loc, scale, target):
    var = scale.double() ** 2
    per_dim = 0.5 * (
        math.log(2 * math.pi) + var.log() + (target.double() - loc.double()) ** 2 / var
    )
    return per_dim.sum(-1)


@pytest.mark.parametrize("target_scale", [1.0, 50.0])
def test_matches_hand_computation(target_scale):
    model = GaussianTransitionModel(6, 2, 3, num_cells=16, depth=2)
    loss_fn = TransitionModelLoss(model, target_scale=target_scale)
    batch = _batch()
    loss = loss_fn(batch)["loss_transition"]
    out = model(batch.select("observation", "action").clone())
    target = (batch["next", "achieved_goal"] - batch["achieved_goal"]) * target_scale
    expected = _hand_nll(out["loc"], out["scale"], target).mean()
    torch.testing.assert_close(loss.double(), expected, rtol=1e-5, atol=1e-5)


def test_reductions_and_input_untouched():
    model = GaussianTransitionModel(6, 2, 3, num_cells=16, depth=1).eval()
    batch = _batch()
    keys_before = set(batch.keys(True, True))
    per_sample = TransitionModelLoss(model, reduction="none")(batch)["loss_transition"]
    assert per_sample.shape == (32,)
    total = TransitionModelLoss(model, reduction="sum")(batch)["loss_transition"]
    mean = TransitionModelLoss(model)(batch)["loss_transition"]
    torch.testing.assert_close(total, per_sample.sum())
    torch.testing.assert_close(mean, per_sample.mean())
    assert set(batch.keys(True, True)) == keys_before  # no loc/scale written into the input


def test_set_keys_and_model_out_keys():
    model = GaussianTransitionModel(
        6, 2, 2, num_cells=8, depth=1, out_keys=("mu", "sigma"), observation_key="obs"
    )
    loss_fn = TransitionModelLoss(model)
    assert loss_fn.tensor_keys.loc == "mu" and loss_fn.tensor_keys.scale == "sigma"
    loss_fn.set_keys(target=("object", "pos"), next_target=("next", "object", "pos"))
    b = _batch(target_dim=2)
    batch = TensorDict(
        {
            "obs": b["observation"],
            "action": b["action"],
            "object": {"pos": b["achieved_goal"]},
            "next": {"object": {"pos": b["next", "achieved_goal"]}},
        },
        [32],
    )
    assert set(loss_fn.in_keys) == {"obs", "action", ("object", "pos"), ("next", "object", "pos")}
    loss = loss_fn(batch)["loss_transition"]
    assert torch.isfinite(loss)
    with pytest.raises(ValueError, match="not an accepted tensordict key"):
        loss_fn.set_keys(observation="x")


def test_generic_tensordict_module():
    net = nn.Linear(8, 6)

    class Head(nn.Module):
        def forward(self, obs, act):
            loc, raw = net(torch.cat([obs, act], -1)).chunk(2, -1)
            return loc, nn.functional.softplus(raw) + 1e-3

    model = TensorDictModule(Head(), in_keys=["observation", "action"], out_keys=["loc", "scale"])
    loss = TransitionModelLoss(model)(_batch())["loss_transition"]
    loss.backward()
    assert net.weight.grad is not None


def test_training_lowers_nll_and_learns_the_dynamics(one_thread):
    """A small model fits s' - s = A a + noise; the loss approaches the noise entropy."""
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    a_mat = torch.randn(2, 3, generator=g)
    model = GaussianTransitionModel(6, 2, 3, num_cells=32, depth=2, activation_class=nn.ReLU)
    loss_fn = TransitionModelLoss(model, target_scale=10.0)
    opt = torch.optim.Adam(model.parameters(), lr=5e-3)
    noise = 0.01

    def sample(n):
        b = _batch(n, seed=int(torch.randint(0, 10**6, (1,), generator=g)))
        b["next", "achieved_goal"] = (
            b["achieved_goal"] + b["action"] @ a_mat * 0.1 + noise * torch.randn(n, 3, generator=g)
        )
        return b

    first = loss_fn(sample(256))["loss_transition"].item()
    for _ in range(150):
        loss = loss_fn(sample(128))["loss_transition"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    model.eval()
    test = sample(512)
    final = loss_fn(test)["loss_transition"].item()
    # the target noise is noise * 10 = 0.1 per dim: optimal NLL = 3 * 0.5 * log(2 pi e 0.01) = -2.65
    assert final < first - 2.0
    assert final < 0.0
    pred = model(test.select("observation", "action").clone())["loc"]
    true = test["action"] @ a_mat  # (0.1 * A a) * target_scale
    assert (pred - true).abs().mean() < 0.15


def test_errors():
    model = GaussianTransitionModel(6, 2, 2, num_cells=8, depth=1)
    with pytest.raises(ValueError, match="target_dim"):
        TransitionModelLoss(model)(_batch(target_dim=3))
    with pytest.raises(ValueError, match="reduction"):
        TransitionModelLoss(model, reduction="max")
    with pytest.raises(TypeError, match="TensorDictModule"):
        TransitionModelLoss(nn.Linear(3, 3))
