"""Hyperbolic tangent computed as ``2 * sigmoid(2x) - 1``, for the CAI transition model on CPUs.

The CAI transition model (Seitzer, Schölkopf & Martius 2021, https://arxiv.org/abs/2106.03443;
the authors' release ``martius-lab/cid-in-rl``: 4 x 256 tanh layers) spends a large share of its
CPU time in ``torch.tanh``: torch's vectorised tanh is several times slower than its sigmoid on
CPUs (``benchmarks/tanh_speed.py`` measures both on the host it runs on and writes
``benchmarks/results/tanh_speed.json``). :class:`SigmoidTanh` computes the same function through
the identity ``tanh(x) = 2 sigmoid(2x) - 1`` (absolute difference to ``torch.tanh`` below
``3e-7`` in float32) and its gradient as ``1 - tanh(x)^2`` from the saved output, as
``torch.tanh`` does. On other devices it calls ``torch.tanh``.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["SigmoidTanh", "sigmoid_tanh", "sigmoid_tanh_"]


def _cpu_float(x: torch.Tensor) -> bool:
    return x.device.type == "cpu" and x.dtype in (torch.float32, torch.float64)


def sigmoid_tanh_(x: torch.Tensor) -> torch.Tensor:
    """In-place ``tanh`` of ``x`` (no autograd), as ``2 * sigmoid(2x) - 1`` on CPU float tensors.

    Examples:
        >>> x = torch.linspace(-4, 4, 9)
        >>> bool(torch.allclose(sigmoid_tanh_(x.clone()), torch.tanh(x), atol=3e-7))
        True
    """
    if not _cpu_float(x):
        return torch.tanh_(x)
    return torch.sigmoid_(x.mul_(2.0)).mul_(2.0).sub_(1.0)


class _SigmoidTanhFunction(torch.autograd.Function):
    @staticmethod
    def forward(x: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(x * 2.0).mul_(2.0).sub_(1.0)

    @staticmethod
    def setup_context(ctx, inputs, output) -> None:
        ctx.save_for_backward(output)

    @staticmethod
    def backward(ctx, grad_output: torch.Tensor) -> torch.Tensor:
        (y,) = ctx.saved_tensors
        return torch.ops.aten.tanh_backward(grad_output, y)


def sigmoid_tanh(x: torch.Tensor) -> torch.Tensor:
    """``tanh(x)`` with autograd, as ``2 * sigmoid(2x) - 1`` on CPU float tensors.

    Examples:
        >>> x = torch.randn(5, requires_grad=True)
        >>> sigmoid_tanh(x).sum().backward()
        >>> bool(torch.allclose(x.grad, 1 - torch.tanh(x.detach()) ** 2, atol=1e-6))
        True
    """
    if not _cpu_float(x):
        return torch.tanh(x)
    if torch.is_grad_enabled() and x.requires_grad:
        return _SigmoidTanhFunction.apply(x)
    return _SigmoidTanhFunction.forward(x)


class SigmoidTanh(nn.Module):
    """Drop-in :class:`torch.nn.Tanh`, computed as ``2 * sigmoid(2x) - 1`` on CPU.

    The same function as ``nn.Tanh`` (float32 outputs within ``3e-7`` of ``torch.tanh``; the
    gradient is ``1 - y^2`` of the output ``y``), faster on CPUs where torch's tanh kernel is
    the slow one (see the module docstring). The default hidden activation of
    :class:`~torchrl_oc.modules.transition_model.GaussianTransitionModel`.

    Examples:
        >>> act = SigmoidTanh()
        >>> x = torch.randn(3, 4)
        >>> bool(torch.allclose(act(x), nn.Tanh()(x), atol=3e-7))
        True
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return sigmoid_tanh(x)
