"""What the slot-model losses share: an optional model to run, a weight, a reduction."""

from __future__ import annotations

from typing import Literal

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.objectives.common import LossModule


class _SlotModelLoss(LossModule):
    """Base of the slot losses: ``weight * reduce(per-sample loss)`` under ``out_keys[0]``.

    Subclasses set ``out_keys`` and implement ``_per_sample(tensordict) -> [*B]`` and
    ``_read_keys``. When ``model`` is given it is run on a shallow copy of the input first (so
    the loss also trains it); otherwise the loss reads predictions a shared forward pass already
    wrote (see :class:`~torchrl_oc.objectives.CombinedLoss`).
    """

    default_keys = None
    out_keys: list[str] = []

    def __init__(
        self,
        model: TensorDictModuleBase | None = None,
        *,
        weight: float = 1.0,
        reduction: Literal["mean", "sum", "none"] = "mean",
    ) -> None:
        super().__init__()
        if reduction not in ("mean", "sum", "none"):
            raise ValueError(f"reduction must be 'mean', 'sum' or 'none', got {reduction!r}.")
        if not (isinstance(weight, (int, float)) and weight >= 0):
            raise ValueError(f"weight must be a non-negative float, got {weight!r}.")
        if model is not None and not hasattr(model, "in_keys"):
            raise TypeError(
                f"model must be a tensordict module with in_keys/out_keys (got {type(model)}); "
                "wrap a plain nn.Module with tensordict.nn.TensorDictModule."
            )
        self.slot_model = model
        self.weight = float(weight)
        self.reduction = reduction

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    def _read_keys(self) -> list[NestedKey]:
        raise NotImplementedError

    def _per_sample(self, tensordict: TensorDictBase) -> torch.Tensor:
        raise NotImplementedError

    @property
    def in_keys(self) -> list[NestedKey]:
        """The entries :meth:`forward` reads (the model's in-keys when it runs the model)."""
        keys = list(self._read_keys())
        if self.slot_model is not None:
            produced = set(self.slot_model.out_keys)
            keys = [*self.slot_model.in_keys, *(k for k in keys if k not in produced)]
        return list(dict.fromkeys(keys))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Compute the weighted loss on ``tensordict`` (not modified)."""
        if self.slot_model is not None:
            tensordict = self.slot_model(tensordict.copy())
        loss = self._reduce_loss(self._per_sample(tensordict), tensordict)
        return TensorDict({self.out_keys[0]: self.weight * loss}, batch_size=[])

    def extra_repr(self) -> str:
        return f"weight={self.weight}, reduction={self.reduction!r}"


def _check_same_shape(name: str, prediction: torch.Tensor, target: torch.Tensor, hint: str):
    if prediction.shape != target.shape:
        raise ValueError(
            f"{name}: the prediction has shape {tuple(prediction.shape)} but the target "
            f"{tuple(target.shape)}; {hint}"
        )
