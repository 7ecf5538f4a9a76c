"""Goal-conditioned MLP actor / critic bodies with running input normalisation (DDPG + HER)."""

from __future__ import annotations

import torch
from torch import nn
from torchrl.modules import MLP

__all__ = ["GoalConditionedMLP", "RunningNormalizer"]


class RunningNormalizer(nn.Module):
    """Running mean / std normalisation with clipping, updated explicitly from data.

    ``forward(x) = clamp((x - mean) / max(std, eps), -clip, clip)``, the normaliser of the HER
    reference implementation (Andrychowicz et al. 2017, https://arxiv.org/abs/1707.01495; clip 5,
    eps 0.01). Statistics change only through :meth:`update` (e.g. with every collected batch),
    in place, so every network holding this module sees the same statistics; they live in buffers
    and so are saved with ``state_dict``.

    Args:
        size (int): feature size (last dim).

    Keyword Args:
        eps (float): floor of the standard deviation. Defaults to 0.01.
        clip (float): bound of the normalised values. Defaults to 5.

    Examples:
        >>> import torch
        >>> norm = RunningNormalizer(2)
        >>> norm.update(torch.tensor([[0.0, 10.0], [2.0, 30.0]]))
        >>> norm.mean, norm.std
        (tensor([ 1., 20.]), tensor([ 1., 10.]))
        >>> norm(torch.tensor([[3.0, 20.0], [100.0, 20.0]]))
        tensor([[2., 0.],
                [5., 0.]])
    """

    def __init__(self, size: int, *, eps: float = 0.01, clip: float = 5.0) -> None:
        super().__init__()
        if isinstance(size, bool) or not isinstance(size, int) or size < 1:
            raise ValueError(f"size must be a positive int, got {size!r}.")
        if not eps > 0 or not clip > 0:
            raise ValueError(f"eps and clip must be > 0, got eps={eps!r}, clip={clip!r}.")
        self.size, self.eps, self.clip = size, float(eps), float(clip)
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))
        self.register_buffer("sum", torch.zeros(size, dtype=torch.float64))
        self.register_buffer("sumsq", torch.zeros(size, dtype=torch.float64))
        self.register_buffer("mean", torch.zeros(size))
        self.register_buffer("std", torch.ones(size))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        """Add the rows of ``x`` ``[*B, size]`` to the statistics."""
        if x.shape[-1:] != (self.size,):
            raise ValueError(f"Expected a last dim of {self.size}, got shape {tuple(x.shape)}.")
        if not torch.isfinite(x).all():
            raise ValueError("RunningNormalizer.update got NaN or inf values.")
        x = x.reshape(-1, self.size).double()
        self.count += x.shape[0]
        self.sum += x.sum(0)
        self.sumsq += x.pow(2).sum(0)
        mean = self.sum / self.count
        var = (self.sumsq / self.count - mean.pow(2)).clamp_min(0.0)
        self.mean.copy_(mean)
        self.std.copy_(var.sqrt().clamp_min(self.eps))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return ((x - self.mean) / self.std).clamp(-self.clip, self.clip)


class GoalConditionedMLP(nn.Module):
    """MLP on ``[norm(observation), norm(goal)(, action)]``: a DDPG+HER actor or critic body.

    The networks of the HER reference implementation (Andrychowicz et al. 2017,
    https://arxiv.org/abs/1707.01495) and of the CAI agents (Seitzer, Schölkopf & Martius 2021,
    https://arxiv.org/abs/2106.03443): 3 x 256 ReLU; the actor ends in ``tanh`` scaled by the
    action bound, the critic reads the action divided by it. Observation and goal are normalised
    inside the network (so relabelled goals are normalised too) by shared
    :class:`RunningNormalizer` s.

    Args:
        observation_norm (RunningNormalizer): normaliser of the observation.
        goal_norm (RunningNormalizer): normaliser of the goal.
        out_features (int): 4 for a Fetch actor, 1 for a critic.

    Keyword Args:
        action_dim (int): size of an action input (critic); 0 for none (actor). Defaults to 0.
        num_cells (int): hidden width. Defaults to 256.
        depth (int): hidden layers. Defaults to 3.
        tanh_output (bool): end in ``action_scale * tanh`` (actor). Defaults to ``False``.
        action_scale (float): the action bound. Defaults to 1.

    Examples:
        >>> import torch
        >>> obs_norm, goal_norm = RunningNormalizer(25), RunningNormalizer(3)
        >>> actor = GoalConditionedMLP(obs_norm, goal_norm, 4, tanh_output=True)
        >>> critic = GoalConditionedMLP(obs_norm, goal_norm, 1, action_dim=4)
        >>> obs, goal = torch.randn(7, 25), torch.randn(7, 3)
        >>> action = actor(obs, goal)
        >>> critic(obs, goal, action).shape, bool(action.abs().max() <= 1)
        (torch.Size([7, 1]), True)
    """

    def __init__(
        self,
        observation_norm: RunningNormalizer,
        goal_norm: RunningNormalizer,
        out_features: int,
        *,
        action_dim: int = 0,
        num_cells: int = 256,
        depth: int = 3,
        tanh_output: bool = False,
        action_scale: float = 1.0,
    ) -> None:
        super().__init__()
        self.observation_norm = observation_norm
        self.goal_norm = goal_norm
        self.action_dim = action_dim
        self.tanh_output = tanh_output
        self.action_scale = float(action_scale)
        self.mlp = MLP(
            in_features=observation_norm.size + goal_norm.size + action_dim,
            out_features=out_features,
            num_cells=num_cells,
            depth=depth,
            activation_class=nn.ReLU,
        )

    def forward(
        self, observation: torch.Tensor, goal: torch.Tensor, action: torch.Tensor | None = None
    ) -> torch.Tensor:
        parts = [self.observation_norm(observation), self.goal_norm(goal)]
        if self.action_dim:
            if action is None:
                raise ValueError("This network was built with action_dim > 0: pass the action.")
            parts.append(action / self.action_scale)
        out = self.mlp(torch.cat(parts, -1))
        return self.action_scale * torch.tanh(out) if self.tanh_output else out
