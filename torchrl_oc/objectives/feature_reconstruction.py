"""Feature reconstruction loss of DINOSAUR."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from torchrl_oc.objectives._slot_loss import _check_same_shape, _SlotModelLoss

__all__ = ["FeatureReconstructionLoss"]


class FeatureReconstructionLoss(_SlotModelLoss):
    """Mean squared error between decoded and target patch features.

    DINOSAUR (Seitzer et al., "Bridging the Gap to Real-World Object-Centric Learning", ICLR 2023,
    https://arxiv.org/abs/2209.14860): the slots are decoded into the frozen ViT's patch features,
    ``mean_{N,F} (recon_features - features)^2`` per sample ``[*B]``; the target is detached (the
    encoder is not trained through it). VideoSAUR (https://arxiv.org/abs/2306.04829) adds it with
    weight ``alpha`` (0.1 on real videos) to the temporal similarity loss.

    Args:
        model (TensorDictModuleBase, optional): run on (a shallow copy of) the input first (e.g.
            a :class:`~tensordict.nn.TensorDictModule` around
            :class:`~torchrl_oc.modules.Dinosaur` writing ``"features"`` and
            ``"recon_features"``); without it both are read from the input.

    Keyword Args:
        weight (float): factor on the loss. Defaults to 1.0.
        reduction (str): ``"mean"`` (default), ``"sum"`` or ``"none"`` over the batch.

    Returns (forward):
        TensorDict: ``loss_feature``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> features = torch.randn(4, 16, 8)  # [*B, N, F]
        >>> td = TensorDict(features=features, recon_features=features + 0.5, batch_size=[4])
        >>> FeatureReconstructionLoss(weight=2.0)(td)["loss_feature"]
        tensor(0.5000)
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable tensordict keys.

        Attributes:
            features (NestedKey): target features ``[*B, N, F]``. Defaults to ``"features"``.
            recon_features (NestedKey): decoded features ``[*B, N, F]``. Defaults to
                ``"recon_features"``.
        """

        features: NestedKey = "features"
        recon_features: NestedKey = "recon_features"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    out_keys = ["loss_feature"]

    def _read_keys(self) -> list[NestedKey]:
        return [self.tensor_keys.features, self.tensor_keys.recon_features]

    def _per_sample(self, tensordict: TensorDictBase) -> torch.Tensor:
        recon = tensordict.get(self.tensor_keys.recon_features)
        target = tensordict.get(self.tensor_keys.features)
        _check_same_shape(
            "FeatureReconstructionLoss",
            recon,
            target,
            "decode as many patches of the same size as the feature extractor gives.",
        )
        if recon.ndim < 2:
            raise ValueError(f"features must be [*B, N, F], got shape {tuple(recon.shape)}.")
        error = (recon - target.to(recon.dtype).detach()).square()
        return error.flatten(-2).mean(-1)
