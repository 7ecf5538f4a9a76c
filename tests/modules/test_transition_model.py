"""Tests for torchrl_oc.modules.transition_model.GaussianTransitionModel."""

import copy
import pickle

import pytest
import torch
from tensordict import TensorDict
from torch import nn
from torchrl.envs.transforms.rnd import RunningMeanStd

from torchrl_oc.modules.activations import SigmoidTanh
from torchrl_oc.modules.transition_model import GaussianTransitionModel


def _td(batch, obs_dim=25, act_dim=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            "observation": torch.randn(*batch, obs_dim, generator=g),
            "action": torch.rand(*batch, act_dim, generator=g) * 2 - 1,
        },
        batch,
    )


@pytest.mark.parametrize("variance_head", ["shared", "spectral"])
@pytest.mark.parametrize("input_norm", ["batchnorm", "running", None])
@pytest.mark.parametrize("batch", [(), (6,), (2, 3, 4)])
def test_shapes_any_batch(input_norm, batch, variance_head):
    model = GaussianTransitionModel(
        25, 4, 3, num_cells=16, depth=2, input_norm=input_norm, variance_head=variance_head
    )
    model.eval()
    td = model(_td(batch))
    assert td["loc"].shape == (*batch, 3) and td["scale"].shape == (*batch, 3)
    assert td["loc"].dtype == torch.float32
    assert (td["scale"] > 0).all()


@pytest.mark.parametrize("input_norm", ["batchnorm", "running", None])
def test_eval_output_independent_of_batch_layout(input_norm):
    model = GaussianTransitionModel(25, 4, 3, num_cells=16, depth=2, input_norm=input_norm)
    model.train()
    model(_td((64,), seed=1))  # update the normalisation statistics once
    model.eval()
    td = _td((12,))
    flat = model(td.clone())
    folded = model(td.clone().reshape(3, 4))
    torch.testing.assert_close(folded["loc"].reshape(12, 3), flat["loc"])
    torch.testing.assert_close(folded["scale"].reshape(12, 3), flat["scale"])


def test_training_mode_any_batch_shape():
    model = GaussianTransitionModel(25, 4, 3, num_cells=16, depth=2)  # batch-norm, train mode
    td = model(_td((4, 8)))
    assert td["loc"].shape == (4, 8, 3)


def test_broadcast_observation_against_actions():
    model = GaussianTransitionModel(5, 2, 3, num_cells=16, depth=1).eval()
    obs, act = torch.randn(7, 1, 5), torch.rand(7, 10, 2)
    loc, scale = model.loc_scale(obs, act)
    assert loc.shape == scale.shape == (7, 10, 3)
    loc_full, _ = model.loc_scale(obs.expand(7, 10, 5), act)
    torch.testing.assert_close(loc, loc_full)


def test_variance_clamped_to_bounds():
    model = GaussianTransitionModel(
        3, 1, 2, num_cells=8, depth=1, input_norm=None, min_var=1e-8, max_var=200.0
    )
    last = model.mlp[-1]
    obs, act = torch.randn(4, 3), torch.rand(4, 1)
    with torch.no_grad():
        last.weight.zero_()
        last.bias[2:] = 1e4
        _, scale = model.loc_scale(obs, act)
        torch.testing.assert_close(scale.square(), torch.full((4, 2), 200.0))
        last.bias[2:] = -1e4
        _, scale = model.loc_scale(obs, act)
        torch.testing.assert_close(scale.square(), torch.full((4, 2), 1e-8))
        last.bias[2:] = 0.0  # softplus(0) + min_var
        _, scale = model.loc_scale(obs, act)
        expected = torch.nn.functional.softplus(torch.zeros(())) + 1e-8
        torch.testing.assert_close(scale.square(), expected.expand(4, 2))


def test_architecture_options_and_orthogonal_init():
    model = GaussianTransitionModel(
        25, 4, 3, num_cells=64, depth=3, activation_class=nn.ReLU, input_norm="batchnorm"
    )
    linears = [m for m in model.mlp if isinstance(m, nn.Linear)]
    assert [lin.out_features for lin in linears] == [64, 64, 64, 6]
    assert linears[0].in_features == 29
    assert sum(isinstance(m, nn.ReLU) for m in model.mlp) == 3
    # orthogonal init: square hidden layers are orthogonal, biases zero
    w = linears[1].weight
    torch.testing.assert_close(w @ w.T, torch.eye(64), atol=1e-5, rtol=0)
    assert all((lin.bias == 0).all() for lin in linears)
    # non-affine batch-norm: no learnable parameters in the normaliser
    assert isinstance(model.norm, nn.BatchNorm1d) and not list(model.norm.parameters())
    # reference RL configuration
    ref = GaussianTransitionModel(25, 4, 3)
    assert sum(isinstance(m, SigmoidTanh) for m in ref.mlp) == 4  # tanh
    assert [m.out_features for m in ref.mlp if isinstance(m, nn.Linear)] == [256] * 4 + [6]


def test_batchnorm_stats_updated_in_train_only():
    model = GaussianTransitionModel(25, 4, 3, num_cells=16, depth=1)
    before = model.norm.running_mean.clone()
    model.eval()
    model(_td((32,)))
    torch.testing.assert_close(model.norm.running_mean, before)
    model.train()
    td = _td((32,))
    td["observation"] += 3.0
    model(td)
    assert (model.norm.running_mean[:25] > 0.2).all()


def test_running_norm_tracks_input_statistics():
    model = GaussianTransitionModel(2, 1, 1, num_cells=8, depth=1, input_norm="running")
    assert isinstance(model.norm, RunningMeanStd)
    g = torch.Generator().manual_seed(0)
    td = TensorDict(
        {
            "observation": torch.randn(2000, 2, generator=g) * 3.0 + 5.0,
            "action": torch.rand(2000, 1, generator=g),
        },
        [2000],
    )
    model.train()
    model(td)
    torch.testing.assert_close(model.norm.mean[:2], torch.full((2,), 5.0), atol=0.3, rtol=0)
    torch.testing.assert_close(model.norm.var[:2].sqrt(), torch.full((2,), 3.0), atol=0.3, rtol=0)
    count = model.norm.count.clone()
    model.eval()
    model(td)
    assert model.norm.count == count


def test_custom_keys():
    model = GaussianTransitionModel(
        25,
        4,
        3,
        num_cells=8,
        depth=1,
        observation_key=("agent", "obs"),
        action_key="act",
        out_keys=(("pred", "mu"), ("pred", "sigma")),
    ).eval()
    td = _td((5,))
    td = TensorDict({"agent": {"obs": td["observation"]}, "act": td["action"]}, [5])
    model(td)
    assert td["pred", "mu"].shape == (5, 3) and td["pred", "sigma"].shape == (5, 3)
    assert model.in_keys == [("agent", "obs"), "act"]


def test_float64_input_accepted():
    model = GaussianTransitionModel(25, 4, 3, num_cells=8, depth=1).eval()
    td = _td((3,)).double()
    assert model(td)["loc"].dtype == torch.float32


@pytest.mark.parametrize("variance_head", ["shared", "spectral"])
def test_gradients_reach_all_layers(variance_head):
    model = GaussianTransitionModel(25, 4, 3, num_cells=8, depth=2, variance_head=variance_head)
    td = model(_td((16,)))
    (td["loc"].sum() + td["scale"].sum()).backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in model.parameters())


def test_bad_inputs():
    model = GaussianTransitionModel(25, 4, 3, num_cells=8, depth=1).eval()
    with pytest.raises(ValueError, match="observation_dim=25"):
        model(_td((3,), obs_dim=24))
    with pytest.raises(ValueError, match="action_dim=4"):
        model(_td((3,), act_dim=2))
    with pytest.raises(ValueError, match="do not broadcast"):
        model.loc_scale(torch.randn(3, 25), torch.rand(4, 4))
    with pytest.raises(ValueError, match="input_norm"):
        GaussianTransitionModel(25, 4, 3, input_norm="layernorm")
    with pytest.raises(ValueError, match="min_var"):
        GaussianTransitionModel(25, 4, 3, min_var=1.0, max_var=0.5)
    with pytest.raises(ValueError, match="target_dim"):
        GaussianTransitionModel(25, 4, 0)
    with pytest.raises(ValueError, match="variance_head must be one of"):
        GaussianTransitionModel(25, 4, 3, variance_head="separate")
    with pytest.raises(ValueError, match="depth >= 1"):
        GaussianTransitionModel(25, 4, 3, depth=0, variance_head="spectral")
    with pytest.raises(ValueError, match="out_keys"):
        GaussianTransitionModel(25, 4, 3, out_keys=("loc",))


def test_spectral_variance_head():
    torch.manual_seed(0)
    model = GaussianTransitionModel(25, 4, 3, num_cells=32, depth=2, variance_head="spectral")
    # the offset gives variance 1 where the variance layer outputs 0 (its bias starts at 0)
    unit = torch.nn.functional.softplus(torch.tensor(model.var_offset)) + model.min_var
    assert float(unit) == pytest.approx(1.0)
    assert (model.var_head.bias == 0).all()

    model = GaussianTransitionModel(25, 4, 3, num_cells=32, depth=2, variance_head="spectral")
    with torch.no_grad():
        model.var_head.weight.mul_(50.0)
    model.train()
    for _ in range(20):  # power iterations run in training-mode forwards
        model(_td((64,)))
    sigma = torch.linalg.matrix_norm(model.var_head.normalized_weight().detach(), ord=2)
    assert sigma == pytest.approx(1.0, abs=1e-2)  # 50x the orthogonal weight, normalised back

    clone = GaussianTransitionModel(25, 4, 3, num_cells=32, depth=2, variance_head="spectral")
    clone.load_state_dict(model.state_dict())  # the singular-vector estimate travels with it
    assert torch.equal(clone.var_head.u, model.var_head.u)
    pickle.loads(pickle.dumps(model))  # collector workers receive the model pickled
    copy.deepcopy(model)
    td = _td((7,))
    torch.testing.assert_close(clone.eval()(td.clone())["scale"], model.eval()(td.clone())["scale"])
