"""Several weighted slot losses on one forward pass of a shared model."""

from __future__ import annotations

from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import nn
from torchrl.objectives.common import LossModule

from torchrl_oc.objectives._slot_loss import _SlotModelLoss

__all__ = ["CombinedLoss"]


class CombinedLoss(LossModule):
    """Run ``model`` once, then every loss on its outputs; returns all their ``loss_*`` entries.

    Each loss carries its own ``weight`` (e.g. VideoSAUR's ``L_sim + 0.1 L_rec``,
    https://arxiv.org/abs/2306.04829), so the total objective is the sum of the returned
    entries, as for every TorchRL loss: ``sum(loss_td.values())``.

    Args:
        *losses: slot losses built without a model of their own
            (:class:`~torchrl_oc.objectives.PixelReconstructionLoss`,
            :class:`~torchrl_oc.objectives.FeatureReconstructionLoss`,
            :class:`~torchrl_oc.objectives.TemporalSimilarityLoss`), with distinct out-keys.

    Keyword Args:
        model (TensorDictModuleBase, optional): writes the predictions (and targets) the losses
            read; run on a shallow copy of the input.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_oc.objectives import FeatureReconstructionLoss, TemporalSimilarityLoss
        >>> loss_fn = CombinedLoss(
        ...     TemporalSimilarityLoss(temperature=0.1),
        ...     FeatureReconstructionLoss(weight=0.1),
        ... )
        >>> features = torch.randn(2, 3, 16, 8)  # [*B, T, N, F]
        >>> td = TensorDict(features=features, recon_features=torch.zeros(2, 3, 16, 8),
        ...                 similarity_logits=torch.zeros(2, 3, 16, 16), batch_size=[2])
        >>> out = loss_fn(td)
        >>> sorted(out.keys())
        ['loss_feature', 'loss_similarity']
        >>> total = sum(out.values())
    """

    def __init__(self, *losses: _SlotModelLoss, model: TensorDictModuleBase | None = None) -> None:
        super().__init__()
        if not losses:
            raise ValueError("CombinedLoss needs at least one loss.")
        names: list[str] = []
        for loss in losses:
            if not isinstance(loss, _SlotModelLoss):
                raise TypeError(f"{type(loss).__name__} is not a torchrl_oc slot loss.")
            if loss.slot_model is not None:
                raise ValueError(
                    f"{type(loss).__name__} was built with its own model; build the losses "
                    "without one and pass the shared model to CombinedLoss(model=...)."
                )
            names += loss.out_keys
        if len(set(names)) != len(names):
            raise ValueError(f"the losses write the same keys {names}; combine distinct losses.")
        if model is not None and not hasattr(model, "in_keys"):
            raise TypeError(
                f"model must be a tensordict module (got {type(model)}); wrap a plain nn.Module "
                "with tensordict.nn.TensorDictModule."
            )
        self.losses = nn.ModuleList(losses)
        self.slot_model = model
        self.out_keys = names

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    @property
    def in_keys(self) -> list[NestedKey]:
        """The entries :meth:`forward` reads."""
        keys = [k for loss in self.losses for k in loss.in_keys]
        if self.slot_model is not None:
            produced = set(self.slot_model.out_keys)
            keys = [*self.slot_model.in_keys, *(k for k in keys if k not in produced)]
        return list(dict.fromkeys(keys))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Every loss's entries, computed on one model pass over ``tensordict``."""
        if self.slot_model is not None:
            tensordict = self.slot_model(tensordict.copy())
        out = TensorDict(batch_size=[])
        for loss in self.losses:
            out.update(loss(tensordict))
        return out
