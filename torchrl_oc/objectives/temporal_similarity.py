"""VideoSAUR's temporal similarity loss: predict where each patch's features move k frames ahead."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
import torch.nn.functional as F
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

from torchrl_oc.objectives._slot_loss import _SlotModelLoss

__all__ = ["TemporalSimilarityLoss", "temporal_similarity_targets"]


def temporal_similarity_targets(
    features: torch.Tensor,
    *,
    shift: int = 1,
    temperature: float = 0.075,
    threshold: float = 0.0,
) -> torch.Tensor:
    """Transition probabilities ``P^{t,t+k}`` between the patches of frames t and t+k.

    VideoSAUR (Zadaianchuk, Seitzer et al., NeurIPS 2023, https://arxiv.org/abs/2306.04829,
    eq. 3-4): the affinity ``A = norm(h_t) norm(h_{t+k})^T`` of the L2-normalised patch features
    (cosine similarities in ``[-1, 1]``), entries below ``threshold`` (0: negative similarities)
    masked, and a row-wise softmax of ``A / temperature`` over the remaining entries. A row with
    no entry at or above the threshold becomes uniform.

    Args:
        features (torch.Tensor): ``[*B, T, N, F]`` patch features of T frames (T > shift).

    Keyword Args:
        shift (int): k. Defaults to 1.
        temperature (float): tau (0.075 on MOVi, 0.25 on YT-VIS). Defaults to 0.075.
        threshold (float): similarities below it are masked. Defaults to 0.0.

    Returns:
        torch.Tensor: ``[*B, T - k, N, N]``; row ``[..., t, i, :]`` is the distribution over
        the patches of frame t + k that patch i of frame t moves to.

    Examples:
        >>> import torch
        >>> h = torch.tensor([[[1.0, 0.0], [0.0, 1.0]], [[1.0, 0.0], [-1.0, 0.0]]])  # [T, N, F]
        >>> temporal_similarity_targets(h, temperature=1.0)  # row 0: its negative entry masked
        tensor([[[1.0000, 0.0000],
                 [0.5000, 0.5000]]])
    """
    if features.ndim < 3:
        raise ValueError(f"features must be [*B, T, N, F], got shape {tuple(features.shape)}.")
    if isinstance(shift, bool) or not isinstance(shift, int) or not 1 <= shift < features.shape[-3]:
        raise ValueError(
            f"shift must be an int in [1, T) with T = {features.shape[-3]} frames, got {shift!r}."
        )
    if not temperature > 0:
        raise ValueError(f"temperature must be positive, got {temperature!r}.")
    h = F.normalize(features.float(), dim=-1)
    affinity = torch.einsum("...tnf,...tmf->...tnm", h[..., :-shift, :, :], h[..., shift:, :, :])
    masked = affinity < threshold
    logits = (affinity / temperature).masked_fill(masked, float("-inf"))
    logits = logits.masked_fill(masked.all(-1, keepdim=True), 0.0)  # empty rows: uniform
    return logits.softmax(-1)


class TemporalSimilarityLoss(_SlotModelLoss):
    """Cross-entropy between predicted and feature-derived patch transition probabilities.

    The temporal similarity loss of VideoSAUR (Zadaianchuk, Seitzer et al., "Object-Centric
    Learning for Real-World Videos by Predicting Temporal Feature Similarities", NeurIPS 2023,
    https://arxiv.org/abs/2306.04829, eq. 5): the decoder outputs, from the slots of frame t, N
    logits per patch (``similarity_logits`` ``[*B, T, N, N]``); the target is
    :func:`temporal_similarity_targets` of the frozen features (``features`` ``[*B, T, N, F]``,
    e.g. the keys of the ViT's last block) between frames t and t + ``shift``. The loss per
    sample is ``mean_{t < T-k, i} CE(P^{t,t+k}_i, softmax(y_{t,i}))``; the predictions of the
    last ``shift`` frames have no target and are ignored (logits with ``T - shift`` frames are
    accepted too). VideoSAUR trains ``L_sim + alpha L_rec``: combine with a weighted
    :class:`~torchrl_oc.objectives.FeatureReconstructionLoss` via
    :class:`~torchrl_oc.objectives.CombinedLoss`.

    Args:
        model (TensorDictModuleBase, optional): run on (a shallow copy of) the input first;
            without it ``features`` and ``similarity_logits`` are read from the input.

    Keyword Args:
        shift (int): k, the frames between source and target. Defaults to 1.
        temperature (float): tau. Defaults to 0.075 (the paper's MOVi value).
        threshold (float): similarities below it are masked. Defaults to 0.0.
        weight (float): factor on the loss. Defaults to 1.0.
        reduction (str): ``"mean"`` (default), ``"sum"`` or ``"none"`` over the batch.

    Returns (forward):
        TensorDict: ``loss_similarity``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> features = torch.randn(2, 4, 16, 8)  # [*B, T, N, F]
        >>> logits = torch.zeros(2, 4, 16, 16, requires_grad=True)  # uniform predictions
        >>> td = TensorDict(features=features, similarity_logits=logits, batch_size=[2])
        >>> loss = TemporalSimilarityLoss(temperature=0.1)(td)["loss_similarity"]
        >>> bool(torch.isclose(loss, torch.log(torch.tensor(16.0))))  # CE to uniform = log N
        True
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable tensordict keys.

        Attributes:
            features (NestedKey): target features ``[*B, T, N, F]``. Defaults to ``"features"``.
            similarity_logits (NestedKey): predicted logits ``[*B, T, N, N]`` (or ``T - shift``
                frames). Defaults to ``"similarity_logits"``.
        """

        features: NestedKey = "features"
        similarity_logits: NestedKey = "similarity_logits"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    out_keys = ["loss_similarity"]

    def __init__(
        self,
        model: TensorDictModuleBase | None = None,
        *,
        shift: int = 1,
        temperature: float = 0.075,
        threshold: float = 0.0,
        weight: float = 1.0,
        reduction: Literal["mean", "sum", "none"] = "mean",
    ) -> None:
        super().__init__(model, weight=weight, reduction=reduction)
        if isinstance(shift, bool) or not isinstance(shift, int) or shift < 1:
            raise ValueError(f"shift must be a positive int, got {shift!r}.")
        if not (isinstance(temperature, (int, float)) and temperature > 0):
            raise ValueError(f"temperature must be a positive float, got {temperature!r}.")
        self.shift = shift
        self.temperature = float(temperature)
        self.threshold = float(threshold)

    def _read_keys(self) -> list[NestedKey]:
        return [self.tensor_keys.features, self.tensor_keys.similarity_logits]

    def _per_sample(self, tensordict: TensorDictBase) -> torch.Tensor:
        features = tensordict.get(self.tensor_keys.features)
        logits = tensordict.get(self.tensor_keys.similarity_logits)
        if features.ndim < 3:
            raise ValueError(
                f"features must be [*B, T, N, F] (a video), got shape {tuple(features.shape)}."
            )
        t, n = features.shape[-3], features.shape[-2]
        if t <= self.shift:
            raise ValueError(
                f"features hold {t} frames; shift={self.shift} needs at least {self.shift + 1}."
            )
        batch = features.shape[:-3]
        if logits.shape == (*batch, t, n, n):
            logits = logits[..., : t - self.shift, :, :]
        elif logits.shape != (*batch, t - self.shift, n, n):
            raise ValueError(
                f"similarity_logits must be [*B, T, N, N] = {(*batch, t, n, n)} (or T - shift "
                f"frames), got {tuple(logits.shape)}: the decoder outputs N = {n} logits per patch."
            )
        target = temporal_similarity_targets(
            features.detach(),
            shift=self.shift,
            temperature=self.temperature,
            threshold=self.threshold,
        )
        log_p = logits.float().log_softmax(-1)
        # 0 * -inf would be nan where a logit is -inf and the target 0: select instead
        ce = -torch.where(target > 0, target * log_p, torch.zeros_like(log_p)).sum(-1)
        return ce.flatten(-2).mean(-1)

    def extra_repr(self) -> str:
        return (
            f"shift={self.shift}, temperature={self.temperature}, threshold={self.threshold}, "
            + super().extra_repr()
        )
