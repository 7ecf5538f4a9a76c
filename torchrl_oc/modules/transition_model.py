"""Gaussian transition model of one entity's state change, the density behind CAI.

Causal action influence (Seitzer, Schölkopf & Martius 2021, https://arxiv.org/abs/2106.03443)
needs ``p(s'_j | s, a)`` for an entity j; the paper models it as a diagonal Gaussian whose mean
and variance an MLP predicts from the concatenated ``[s, a]``, trained by maximum likelihood
(see :class:`~torchrl_oc.objectives.transition.TransitionModelLoss`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal

import torch
import torch.nn.functional as F
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import nn
from torchrl.envs.transforms.rnd import RunningMeanStd
from torchrl.modules import MLP

from torchrl_oc.modules.activations import SigmoidTanh, sigmoid_tanh_

__all__ = ["GaussianTransitionModel"]

_INPUT_NORMS = ("batchnorm", "running", None)
_VARIANCE_HEADS = ("shared", "spectral")
_INPLACE_ACTIVATIONS = {
    SigmoidTanh: sigmoid_tanh_,
    nn.Tanh: torch.tanh_,
    nn.ReLU: torch.relu_,
    nn.Sigmoid: torch.sigmoid_,
}


class _SpectralNormLinear(nn.Linear):
    """``nn.Linear`` with its weight divided by its largest singular value (Miyato et al. 2018).

    One power iteration per training-mode forward updates the singular-vector estimate ``u``, as
    :func:`torch.nn.utils.parametrizations.spectral_norm` does. That torch utility is not used:
    parametrized modules cannot be pickled, and the CAI model travels to collector worker
    processes inside the exploration policy.
    """

    def __init__(self, in_features: int, out_features: int) -> None:
        super().__init__(in_features, out_features)
        self.register_buffer("u", F.normalize(torch.randn(out_features), dim=0))

    def normalized_weight(self) -> torch.Tensor:
        weight = self.weight
        if self.training:
            with torch.no_grad():
                v = F.normalize(weight.t() @ self.u, dim=0, eps=1e-12)
                self.u.copy_(F.normalize(weight @ v, dim=0, eps=1e-12))
        v = F.normalize(weight.t() @ self.u, dim=0, eps=1e-12).detach()
        sigma = self.u @ weight @ v
        return weight / sigma

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.linear(x, self.normalized_weight(), self.bias)


class GaussianTransitionModel(TensorDictModuleBase):
    """Diagonal Gaussian over the (scaled) change of one entity's state, given ``[s, a]``.

    The model of ``p(s'_j | s, a)`` used by causal action influence (CAI):
    Seitzer, Schölkopf & Martius, "Causal Influence Detection for Improving Efficiency in
    Reinforcement Learning", NeurIPS 2021, https://arxiv.org/abs/2106.03443.

    An MLP (:class:`torchrl.modules.MLP`, orthogonal weights, zero biases) reads the normalised
    concatenation ``[observation, action]`` and outputs a mean ``loc`` and a variance
    ``softplus(.) + min_var`` clamped to ``[min_var, max_var]``; the module writes ``loc`` and
    ``scale`` (the standard deviation), each ``[*B, target_dim]``. The target the model is trained
    on is set by the loss (by default ``(next achieved_goal - achieved_goal) * target_scale``).

    Reference configurations: RL (CAI bonus / exploration / replay) ``depth=4, num_cells=256,
    input_norm="batchnorm"`` and tanh (the default :class:`SigmoidTanh`); influence-detection study ``depth=3,
    num_cells=256, activation_class=nn.ReLU``.

    The variance comes from one of two heads. ``"shared"``: the MLP's last layer outputs the mean
    and the raw variance together. ``"spectral"`` (the authors' RL release, ``martius-lab/cid-in-rl``
    ``GaussianLikelihoodHead`` with ``use_spectral_norm_var``): separate mean and variance layers on
    the last hidden features, spectral normalisation
    (Miyato et al. 2018, one power iteration per training step) on the variance layer and an offset
    that makes the initial variance 1. Bounding how fast the log-variance can change between states
    keeps it from collapsing on static states, where a tiny variance turns small action-dependent
    errors of the mean into spurious influence (``benchmarks/results/cai_variance_head.json``).

    Input normalisation (on the concatenated input) is updated in training mode only and applied
    as fixed per-feature statistics in eval mode, so put the model in ``eval()`` to score states
    (:class:`~torchrl_oc.cai.scorer.CAIScorer` does this itself).

    Args:
        observation_dim (int): size of the last dim of the observation.
        action_dim (int): size of the last dim of the action.
        target_dim (int): size of the predicted entity state change (e.g. 3 for a position).

    Keyword Args:
        num_cells (int): hidden width. Defaults to 256.
        depth (int): number of hidden layers. Defaults to 4.
        activation_class (type[nn.Module]): hidden activation. Defaults to
            :class:`~torchrl_oc.modules.activations.SigmoidTanh` (tanh, faster on CPUs than
            ``nn.Tanh``, which also works).
        input_norm (str or None): ``"batchnorm"`` (non-affine ``BatchNorm1d``, default),
            ``"running"`` (running mean/std, :class:`torchrl.envs.transforms.rnd.RunningMeanStd`,
            updated on every training-mode forward) or ``None``.
        min_var (float): variance floor. Defaults to 1e-8.
        max_var (float): variance ceiling. Defaults to 200.
        variance_head (str): ``"shared"`` (default) or ``"spectral"``, see above.
        observation_key (NestedKey): observation input key. Defaults to ``"observation"``.
        action_key (NestedKey): action input key. Defaults to ``"action"``.
        out_keys (sequence of two NestedKey): where the mean and the standard deviation are
            written. Defaults to ``("loc", "scale")``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> model = GaussianTransitionModel(25, 4, 3, num_cells=32, depth=2)
        >>> td = TensorDict(
        ...     {"observation": torch.randn(10, 7, 25), "action": torch.rand(10, 7, 4)}, [10, 7]
        ... )
        >>> td = model(td)
        >>> td["loc"].shape, td["scale"].shape
        (torch.Size([10, 7, 3]), torch.Size([10, 7, 3]))
        >>> bool((td["scale"] > 0).all())
        True
    """

    def __init__(
        self,
        observation_dim: int,
        action_dim: int,
        target_dim: int,
        *,
        num_cells: int = 256,
        depth: int = 4,
        activation_class: type[nn.Module] = SigmoidTanh,
        input_norm: Literal["batchnorm", "running"] | None = "batchnorm",
        min_var: float = 1e-8,
        max_var: float = 200.0,
        variance_head: Literal["shared", "spectral"] = "shared",
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
        out_keys: Sequence[NestedKey] = ("loc", "scale"),
    ) -> None:
        super().__init__()
        for name, value in (
            ("observation_dim", observation_dim),
            ("action_dim", action_dim),
            ("target_dim", target_dim),
            ("num_cells", num_cells),
        ):
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}.")
        if not isinstance(depth, int) or depth < 0:
            raise ValueError(f"depth must be a non-negative int, got {depth!r}.")
        if input_norm not in _INPUT_NORMS:
            raise ValueError(f"input_norm must be one of {_INPUT_NORMS}, got {input_norm!r}.")
        if variance_head not in _VARIANCE_HEADS:
            raise ValueError(
                f"variance_head must be one of {_VARIANCE_HEADS}, got {variance_head!r}."
            )
        if variance_head == "spectral" and depth < 1:
            raise ValueError(
                "variance_head='spectral' needs depth >= 1 (its heads read hidden features)."
            )
        if not 0.0 < min_var < max_var:
            raise ValueError(
                f"Need 0 < min_var < max_var, got min_var={min_var}, max_var={max_var}."
            )
        out_keys = list(out_keys)
        if len(out_keys) != 2:
            raise ValueError(
                f"out_keys must name two entries (mean, standard deviation), got {out_keys}."
            )
        self.observation_dim = observation_dim
        self.action_dim = action_dim
        self.target_dim = target_dim
        self.min_var = float(min_var)
        self.max_var = float(max_var)
        self.input_norm = input_norm
        self.variance_head = variance_head
        self.observation_key = observation_key
        self.action_key = action_key
        self.in_keys = [observation_key, action_key]
        self.out_keys = out_keys

        in_dim = observation_dim + action_dim
        if input_norm == "batchnorm":
            self.norm = nn.BatchNorm1d(in_dim, affine=False)
        elif input_norm == "running":
            self.norm = RunningMeanStd(shape=(in_dim,))
        else:
            self.norm = nn.Identity()
        if variance_head == "shared":
            self.mlp = MLP(
                in_features=in_dim,
                out_features=2 * target_dim,
                depth=depth,
                num_cells=num_cells,
                activation_class=activation_class,
            )
        else:  # the hidden layers only; the two heads read their activated output
            self.mlp = MLP(
                in_features=in_dim,
                out_features=num_cells,
                depth=depth - 1,
                num_cells=num_cells,
                activation_class=activation_class,
                activate_last_layer=True,
            )
            self.mean_head = nn.Linear(num_cells, target_dim)
            self.var_head = _SpectralNormLinear(num_cells, target_dim)
        for layer in self.modules():
            if isinstance(layer, nn.Linear):
                nn.init.orthogonal_(layer.weight)
                nn.init.zeros_(layer.bias)
        if variance_head == "spectral":
            # softplus(offset) + min_var = 1: unit initial variance
            self.var_offset = math.log(math.expm1(1.0 - self.min_var))

    def _normalize(self, x: torch.Tensor) -> torch.Tensor:
        if isinstance(self.norm, RunningMeanStd):
            if self.training:
                with torch.no_grad():
                    self.norm.update(x)
            return self.norm.normalize(x).to(x.dtype)
        return self.norm(x)

    def _run_mlp(self, x: torch.Tensor) -> torch.Tensor:
        if torch.is_grad_enabled():
            return self.mlp(x)
        # Inference fast path (same result): activations in place and, under autocast, in
        # float32 -- bf16 tanh is several times slower than fp32 tanh on CPU, and fresh
        # activation buffers cost page faults.
        autocast = torch.is_autocast_enabled(x.device.type)
        for layer in self.mlp:
            if isinstance(layer, nn.Linear):
                x = layer(x)
                continue
            if autocast:
                x = x.float()
            inplace = _INPLACE_ACTIVATIONS.get(type(layer))
            x = inplace(x) if inplace is not None else layer(x)
        return x

    def loc_scale(
        self, observation: torch.Tensor, action: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and standard deviation of the entity's state change.

        Args:
            observation (torch.Tensor): ``[*B, observation_dim]``.
            action (torch.Tensor): ``[*B, action_dim]`` (leading dims broadcast with the
                observation's).

        Returns:
            tuple[torch.Tensor, torch.Tensor]: ``loc`` and ``scale``, each ``[*B, target_dim]``.
        """
        if observation.shape[-1:] != (self.observation_dim,):
            raise ValueError(
                f"Observation last dim is {tuple(observation.shape[-1:])}, but this model was "
                f"built with observation_dim={self.observation_dim}. Pass the full observation "
                "the model was trained on (without the goal) or rebuild the model."
            )
        if action.shape[-1:] != (self.action_dim,):
            raise ValueError(
                f"Action last dim is {tuple(action.shape[-1:])}, but this model was built with "
                f"action_dim={self.action_dim}."
            )
        try:
            batch = torch.broadcast_shapes(observation.shape[:-1], action.shape[:-1])
        except RuntimeError as err:
            raise ValueError(
                f"Observation batch shape {tuple(observation.shape[:-1])} and action batch shape "
                f"{tuple(action.shape[:-1])} do not broadcast."
            ) from err
        dtype = (self.mean_head if self.variance_head == "spectral" else self.mlp[0]).weight.dtype
        x = torch.cat(
            (
                observation.to(dtype).expand(*batch, self.observation_dim),
                action.to(dtype).expand(*batch, self.action_dim),
            ),
            dim=-1,
        ).reshape(-1, self.observation_dim + self.action_dim)
        out = self._run_mlp(self._normalize(x))
        if self.variance_head == "spectral":
            out = torch.cat((self.mean_head(out), self.var_head(out) + self.var_offset), dim=-1)
        loc, raw_var = out.to(torch.promote_types(out.dtype, torch.float32)).chunk(2, dim=-1)
        var = (F.softplus(raw_var) + self.min_var).clamp(self.min_var, self.max_var)
        return loc.reshape(*batch, self.target_dim), var.sqrt().reshape(*batch, self.target_dim)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write ``loc`` and ``scale`` ``[*B, target_dim]`` into ``tensordict`` and return it."""
        loc, scale = self.loc_scale(
            tensordict.get(self.observation_key), tensordict.get(self.action_key)
        )
        tensordict.set(self.out_keys[0], loc)
        tensordict.set(self.out_keys[1], scale)
        return tensordict
