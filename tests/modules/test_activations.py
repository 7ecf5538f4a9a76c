"""SigmoidTanh: the same function and gradient as torch.tanh, in place and in the CAI model."""

import pickle

import pytest
import torch
from torch import nn

from torchrl_oc.modules import GaussianTransitionModel, SigmoidTanh, sigmoid_tanh, sigmoid_tanh_


def test_forward_matches_torch_tanh():
    x = torch.linspace(-20, 20, 100_001)
    assert (SigmoidTanh()(x) - torch.tanh(x)).abs().max() < 3e-7
    xd = x.double()
    assert (sigmoid_tanh(xd) - torch.tanh(xd)).abs().max() < 1e-15
    assert SigmoidTanh()(x).abs().max() <= 1.0


def test_gradient_is_tanh_gradient():
    x = torch.randn(64, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(sigmoid_tanh, (x,))
    y = torch.randn(32, 8, requires_grad=True)
    sigmoid_tanh(y).pow(2).sum().backward()
    ref = y.detach().clone().requires_grad_(True)
    torch.tanh(ref).pow(2).sum().backward()
    torch.testing.assert_close(y.grad, ref.grad, atol=1e-6, rtol=1e-5)


def test_in_place_and_no_grad():
    x = torch.randn(4096, 16)
    ref = torch.tanh(x)
    y = x.clone()
    out = sigmoid_tanh_(y)
    assert out.data_ptr() == y.data_ptr()
    torch.testing.assert_close(out, ref, atol=3e-7, rtol=0)
    with torch.no_grad():
        z = sigmoid_tanh(torch.randn(3, requires_grad=True))
    assert z.grad_fn is None


def test_other_dtypes_use_torch_tanh():
    x = torch.randn(100).bfloat16()
    assert torch.equal(sigmoid_tanh(x), torch.tanh(x))
    assert torch.equal(sigmoid_tanh_(x.clone()), torch.tanh(x))


def test_transition_model_default_and_fast_path():
    model = GaussianTransitionModel(10, 4, 3, num_cells=32, depth=3, variance_head="spectral")
    assert any(isinstance(m, SigmoidTanh) for m in model.mlp)
    model.eval()
    obs, act = torch.randn(50, 1, 10), torch.rand(50, 8, 4) * 2 - 1
    with torch.no_grad():  # the in-place inference path
        loc, scale = model.loc_scale(obs, act)
    loc_g, scale_g = model.loc_scale(obs, act)  # the autograd path
    torch.testing.assert_close(loc, loc_g.detach())
    torch.testing.assert_close(scale, scale_g.detach())
    # the activation holds no state: checkpoints of torch.tanh models load, and it pickles
    tanh_model = GaussianTransitionModel(
        10, 4, 3, num_cells=32, depth=3, variance_head="spectral", activation_class=nn.Tanh
    )
    tanh_model.load_state_dict(model.state_dict())
    tanh_model.eval()
    with torch.no_grad():
        loc_t, _ = tanh_model.loc_scale(obs, act)
    torch.testing.assert_close(loc_t, loc, atol=1e-5, rtol=1e-5)
    clone = pickle.loads(pickle.dumps(model))
    with torch.no_grad():
        torch.testing.assert_close(clone.loc_scale(obs, act)[0], loc)


@pytest.mark.parametrize("shape", [(0, 4), (2, 3, 5)])
def test_any_shape(shape):
    x = torch.randn(shape)
    assert SigmoidTanh()(x).shape == x.shape
