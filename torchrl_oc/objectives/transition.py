"""Maximum-likelihood loss for the Gaussian transition model used by CAI."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.objectives.common import LossModule

__all__ = ["TransitionModelLoss"]


class TransitionModelLoss(LossModule):
    """Gaussian negative log-likelihood of an entity's state change under a transition model.

    Trains the model ``p(s'_j | s, a) = N(loc, diag scale^2)`` of causal action influence
    (Seitzer, Schölkopf & Martius, "Causal Influence Detection for Improving Efficiency in
    Reinforcement Learning", NeurIPS 2021, https://arxiv.org/abs/2106.03443) by maximum likelihood.
    The regression target is ``(tensordict[next_target] - tensordict[target]) * target_scale``
    (reference: Fetch ``achieved_goal`` change times 50). The per-element NLL is
    :func:`torch.nn.functional.gaussian_nll_loss` with ``full=True``; it is summed over the target
    dimensions (the NLL of one transition) and reduced over the batch (``reduction``; masks such as
    ``("collector", "mask")`` are honoured as in every TorchRL loss).

    The model is any tensordict module reading its own in-keys (e.g. observation and action) and
    writing the mean and the standard deviation under ``loc`` / ``scale``; with a
    :class:`~torchrl_oc.modules.transition_model.GaussianTransitionModel` these keys are taken
    from its ``out_keys``. The input tensordict is not modified.

    Args:
        model (TensorDictModuleBase): the transition model (trained through this loss).

    Keyword Args:
        target_scale (float): factor applied to the state change. Defaults to 1.0.
        reduction (str): ``"mean"`` (default), ``"sum"`` or ``"none"`` over the batch.
        eps (float, optional): variance floor passed to ``gaussian_nll_loss``. Defaults to the
            model's ``min_var`` if it has one, else 1e-8.

    Returns (forward):
        TensorDict: ``loss_transition`` (a scalar, or ``[*B]`` with ``reduction="none"``).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_oc.modules.transition_model import GaussianTransitionModel
        >>> model = GaussianTransitionModel(25, 4, 3, num_cells=32, depth=2)
        >>> loss_fn = TransitionModelLoss(model, target_scale=50.0)
        >>> batch = TensorDict(
        ...     {
        ...         "observation": torch.randn(64, 25),
        ...         "action": torch.rand(64, 4) * 2 - 1,
        ...         "achieved_goal": torch.randn(64, 3),
        ...         "next": {"achieved_goal": torch.randn(64, 3)},
        ...     },
        ...     [64],
        ... )
        >>> loss_td = loss_fn(batch)
        >>> loss_td["loss_transition"].backward()
        >>> loss_td["loss_transition"].shape
        torch.Size([])
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable tensordict keys.

        Attributes:
            target (NestedKey): the entity state at step t. Defaults to ``"achieved_goal"``.
            next_target (NestedKey): the entity state at step t+1. Defaults to
                ``("next", "achieved_goal")``.
            loc (NestedKey): the model's mean output. Defaults to ``"loc"``.
            scale (NestedKey): the model's standard-deviation output. Defaults to ``"scale"``.
        """

        target: NestedKey = "achieved_goal"
        next_target: NestedKey = ("next", "achieved_goal")
        loc: NestedKey = "loc"
        scale: NestedKey = "scale"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    out_keys = ["loss_transition"]

    def __init__(
        self,
        model: TensorDictModuleBase,
        *,
        target_scale: float = 1.0,
        reduction: Literal["mean", "sum", "none"] = "mean",
        eps: float | None = None,
    ) -> None:
        super().__init__()
        if reduction not in ("mean", "sum", "none"):
            raise ValueError(f"reduction must be 'mean', 'sum' or 'none', got {reduction!r}.")
        if not hasattr(model, "in_keys"):
            raise TypeError(
                f"model must be a tensordict module with in_keys/out_keys (got {type(model)}); "
                "wrap a plain nn.Module with tensordict.nn.TensorDictModule."
            )
        self.transition_model = model
        self.target_scale = float(target_scale)
        self.reduction = reduction
        self.eps = float(eps if eps is not None else getattr(model, "min_var", 1e-8))
        model_out = list(getattr(model, "out_keys", ()))
        if len(model_out) == 2:
            self.set_keys(loc=model_out[0], scale=model_out[1])

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    @property
    def in_keys(self) -> list[NestedKey]:
        """The entries :meth:`forward` reads: the model's in-keys and the two target keys."""
        keys = [
            *self.transition_model.in_keys,
            self.tensor_keys.target,
            self.tensor_keys.next_target,
        ]
        return list(dict.fromkeys(keys))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Compute ``loss_transition`` on a batch of transitions ``[*B]``."""
        keys = self.tensor_keys
        target = tensordict.get(keys.next_target) - tensordict.get(keys.target)
        target = target * self.target_scale
        out = self.transition_model(tensordict.select(*self.transition_model.in_keys, strict=True))
        loc = out.get(keys.loc)
        scale = out.get(keys.scale)
        if loc.shape != target.shape:
            raise ValueError(
                f"The model predicts {tuple(loc.shape)} but the target "
                f"({keys.next_target} - {keys.target}) has shape {tuple(target.shape)}: the "
                "model's target_dim must equal the target entity's size."
            )
        loss = self._reduce_loss(self._nll(loc, scale, target), tensordict)
        return TensorDict({"loss_transition": loss}, batch_size=[])

    def _nll(self, loc: torch.Tensor, scale: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """Gaussian NLL (``full=True``, variance floor ``eps``) summed over the last dim."""
        return F.gaussian_nll_loss(
            loc, target.to(loc.dtype), scale.square(), full=True, eps=self.eps, reduction="none"
        ).sum(-1)

    def extra_repr(self) -> str:
        return f"target_scale={self.target_scale}, reduction={self.reduction!r}"
