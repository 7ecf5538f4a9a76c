"""Evaluate influence detectors against ground-truth control labels.

Thesis ch. 5 / the CAI paper (https://arxiv.org/abs/2106.03443, Table 1) evaluate a detector by
thresholding a per-transition score (CAI ``C(s_t)``, the entropy ``H(S'_j | s_t)``, contacts)
against the label "the agent is in control of the object at step t", reporting the area under
the ROC curve (AUC), average precision (AP) and the best achievable F1.
:func:`evaluate_influence_detection` does that for several score keys of one TensorDict of
transitions (any batch shape), with the metrics of :mod:`torchrl_oc.metrics.detection`.

Conventions (``DESIGN.md``): ``"cai_score"`` at the root is ``C(s_t)`` for the transition
``s_t -> s_{t+1}``; the label of that transition is ``("next", "control")``.

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from torchrl_oc.cai.evaluation import evaluate_influence_detection
    >>> control = torch.tensor([[False], [True], [True], [False]])
    >>> td = TensorDict(cai_score=torch.tensor([[0.0], [2.0], [1.5], [0.1]]),
    ...                 next=TensorDict(control=control, batch_size=[4]), batch_size=[4])
    >>> evaluate_influence_detection(td, {"cai": "cai_score"})["cai"]["auc"]
    1.0
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from torchrl_oc.metrics.detection import detection_metrics

__all__ = ["evaluate_influence_detection"]


def evaluate_influence_detection(
    data: TensorDictBase,
    score_keys: Mapping[str, NestedKey] | Sequence[NestedKey],
    *,
    label_key: NestedKey = ("next", "control"),
    mask_key: NestedKey | None = None,
) -> dict[str, dict[str, float]]:
    """AUC, AP and best F1 of each score in ``data`` against the control labels.

    Args:
        data: transitions, any batch shape; each score and the label hold one value per
            transition (``[*B]`` or ``[*B, 1]``).
        score_keys: ``{name: key}``, or a list of keys (named by their string form). Boolean
            scores (e.g. contacts) are used as 0/1.
        label_key: the boolean ground-truth label.
        mask_key: optional boolean entry selecting the transitions to evaluate (e.g. valid
            steps of padded episodes).

    Returns:
        ``{name: {"auc", "ap", "f1", "f1_threshold", "positive_rate", "n"}}``.

    Raises:
        KeyError: a score or label key is missing (the available keys are listed).
        ValueError: a score does not have one value per transition, or the labels contain a
            single class.
    """
    if not isinstance(score_keys, Mapping):
        score_keys = {k if isinstance(k, str) else "/".join(k): k for k in score_keys}
    if not score_keys:
        raise ValueError("score_keys is empty; name at least one score to evaluate.")
    available = data.keys(include_nested=True, leaves_only=True)
    for key in [label_key, *score_keys.values()] + ([mask_key] if mask_key else []):
        if key not in available:
            raise KeyError(
                f"Key {key!r} not found in the data; available keys: {sorted(map(str, available))}."
            )
    numel = data.batch_size.numel()
    labels = data.get(label_key)
    if labels.numel() != numel:
        raise ValueError(
            f"The label {label_key!r} must hold one value per transition ({numel}), got shape "
            f"{tuple(labels.shape)}."
        )
    labels = labels.reshape(-1)
    mask = None if mask_key is None else data.get(mask_key).reshape(-1).bool()
    if mask is not None:
        labels = labels[mask]
    results = {}
    for name, key in score_keys.items():
        scores = data.get(key)
        if scores.numel() != numel:
            raise ValueError(
                f"The score {key!r} must hold one value per transition ({numel}), got shape "
                f"{tuple(scores.shape)}; for per-entity scores pass each entity's key."
            )
        scores = scores.reshape(-1).double()
        if mask is not None:
            scores = scores[mask]
        results[name] = detection_metrics(scores, labels)
    return results
