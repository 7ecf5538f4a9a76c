"""Binary detection metrics in torch: ROC curve and AUC, precision-recall curve, AP, best F1.

Used to score an influence detector (a real-valued score per transition, e.g. CAI) against
ground-truth control labels, as in thesis ch. 5 / the CAI paper
(https://arxiv.org/abs/2106.03443, Table 1: AUC, AP and the best achievable F1).
The definitions follow scikit-learn's (``roc_auc_score``, ``average_precision_score``,
``precision_recall_curve``) exactly, ties included: one curve point per distinct score.
Inputs of any shape are flattened; computation is in float64.

Examples:
    >>> import torch
    >>> from torchrl_oc.metrics.detection import average_precision, best_f1, roc_auc
    >>> scores = torch.tensor([0.1, 0.4, 0.35, 0.8])
    >>> labels = torch.tensor([False, False, True, True])
    >>> round(float(roc_auc(scores, labels)), 4)
    0.75
    >>> round(float(average_precision(scores, labels)), 4)
    0.8333
    >>> f1, threshold = best_f1(scores, labels)
    >>> round(float(f1), 4), float(threshold)
    (0.8, 0.3499999940395355)
"""

from __future__ import annotations

import torch

__all__ = [
    "average_precision",
    "best_f1",
    "binary_clf_curve",
    "detection_metrics",
    "precision_recall_curve",
    "roc_auc",
    "roc_curve",
]


def _check(scores: torch.Tensor, labels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    scores = torch.as_tensor(scores)
    labels = torch.as_tensor(labels)
    if scores.numel() != labels.numel():
        raise ValueError(
            f"scores and labels must have the same number of elements, got {tuple(scores.shape)}"
            f" and {tuple(labels.shape)}; pass one score per label."
        )
    if labels.dtype != torch.bool:
        if not bool(((labels == 0) | (labels == 1)).all()):
            raise ValueError("labels must be boolean (or 0/1); got other values.")
        labels = labels.bool()
    scores = scores.reshape(-1).to(torch.float64)
    if not bool(torch.isfinite(scores).all()):
        raise ValueError("scores contain NaN or inf; drop or replace them before scoring.")
    return scores, labels.reshape(-1)


def binary_clf_curve(
    scores: torch.Tensor, labels: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """False and true positive counts at each distinct threshold, highest threshold first.

    Args:
        scores: real-valued scores, any shape (higher = more likely positive).
        labels: booleans (or 0/1) of the same number of elements.

    Returns:
        ``(fps, tps, thresholds)``: counts of false / true positives when predicting positive
        for ``score >= threshold``, for each distinct score in decreasing order.
    """
    scores, labels = _check(scores, labels)
    if scores.numel() == 0:
        raise ValueError("scores and labels are empty; nothing to evaluate.")
    order = torch.sort(scores, descending=True, stable=True).indices
    scores = scores[order]
    labels = labels[order].to(torch.float64)
    distinct = torch.nonzero(scores[1:] != scores[:-1]).reshape(-1)
    last = torch.tensor([scores.numel() - 1], device=scores.device)
    threshold_idx = torch.cat([distinct, last])
    tps = torch.cumsum(labels, 0)[threshold_idx]
    fps = 1 + threshold_idx.to(torch.float64) - tps
    return fps, tps, scores[threshold_idx]


def _require_both_classes(tps: torch.Tensor, fps: torch.Tensor, metric: str) -> None:
    if tps[-1] == 0 or fps[-1] == 0:
        raise ValueError(
            f"{metric} needs both positive and negative labels; got only "
            f"{'negatives' if tps[-1] == 0 else 'positives'}. Evaluate on data with both."
        )


def roc_curve(
    scores: torch.Tensor, labels: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """ROC curve: false positive rate, true positive rate and thresholds.

    Args:
        scores: real-valued scores, any shape.
        labels: booleans of the same number of elements (both classes present).

    Returns:
        ``(fpr, tpr, thresholds)``, starting at ``(0, 0)`` (threshold ``+inf``) and ending at
        ``(1, 1)``; one point per distinct score (no points dropped).
    """
    fps, tps, thresholds = binary_clf_curve(scores, labels)
    _require_both_classes(tps, fps, "roc_curve")
    zero = torch.zeros(1, dtype=torch.float64, device=tps.device)
    fpr = torch.cat([zero, fps / fps[-1]])
    tpr = torch.cat([zero, tps / tps[-1]])
    inf = torch.full((1,), float("inf"), dtype=torch.float64, device=tps.device)
    return fpr, tpr, torch.cat([inf, thresholds])


def roc_auc(scores: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Area under the ROC curve (trapezoidal; ties count one half), a 0-d float64 tensor.

    Args:
        scores: real-valued scores, any shape.
        labels: booleans of the same number of elements (both classes present).

    Returns:
        the AUC in ``[0, 1]`` (0.5 = chance).
    """
    fpr, tpr, _ = roc_curve(scores, labels)
    return torch.trapezoid(tpr, fpr)


def precision_recall_curve(
    scores: torch.Tensor, labels: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Precision-recall curve in scikit-learn's convention.

    Args:
        scores: real-valued scores, any shape.
        labels: booleans of the same number of elements (at least one positive).

    Returns:
        ``(precision, recall, thresholds)``, one entry per distinct score with thresholds
        increasing (as scikit-learn >= 1.8 with ``drop_intermediate=False``); ``precision``
        and ``recall`` have one more entry, the point ``(1, 0)``.
    """
    fps, tps, thresholds = binary_clf_curve(scores, labels)
    if tps[-1] == 0:
        raise ValueError(
            "precision_recall_curve needs at least one positive label; got none. "
            "Evaluate on data with positives."
        )
    precision = tps / (tps + fps)
    recall = tps / tps[-1]
    one = torch.ones(1, dtype=torch.float64, device=tps.device)
    precision = torch.cat([precision.flip(0), one])
    recall = torch.cat([recall.flip(0), torch.zeros_like(one)])
    return precision, recall, thresholds.flip(0)


def average_precision(scores: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Average precision ``sum_n (R_n - R_{n-1}) P_n`` (no interpolation), 0-d float64.

    Args:
        scores: real-valued scores, any shape.
        labels: booleans of the same number of elements (at least one positive).

    Returns:
        the AP in ``[0, 1]`` (chance level = the positive fraction).
    """
    precision, recall, _ = precision_recall_curve(scores, labels)
    return -torch.sum(torch.diff(recall) * precision[:-1])


def best_f1(scores: torch.Tensor, labels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The best F1 score over all thresholds, and the threshold that reaches it.

    Args:
        scores: real-valued scores, any shape.
        labels: booleans of the same number of elements (at least one positive).

    Returns:
        ``(f1, threshold)``: 0-d float64 tensors; predicting ``score >= threshold`` gives
        ``f1``.
    """
    precision, recall, thresholds = precision_recall_curve(scores, labels)
    p, r = precision[:-1], recall[:-1]
    f1 = torch.where(p + r > 0, 2 * p * r / (p + r).clamp_min(1e-300), torch.zeros_like(p))
    best = torch.argmax(f1)
    return f1[best], thresholds[best]


def detection_metrics(scores: torch.Tensor, labels: torch.Tensor) -> dict[str, float]:
    """AUC, AP, best F1 (and its threshold) and the positive rate, as Python floats.

    Args:
        scores: real-valued scores, any shape.
        labels: booleans of the same number of elements (both classes present).

    Returns:
        ``{"auc", "ap", "f1", "f1_threshold", "positive_rate", "n"}``.

    Examples:
        >>> import torch
        >>> m = detection_metrics(torch.tensor([0.0, 1.0, 2.0]), torch.tensor([0, 0, 1]))
        >>> m["auc"], m["ap"], m["f1"]
        (1.0, 1.0, 1.0)
    """
    scores, labels = _check(scores, labels)
    f1, threshold = best_f1(scores, labels)
    return {
        "auc": float(roc_auc(scores, labels)),
        "ap": float(average_precision(scores, labels)),
        "f1": float(f1),
        "f1_threshold": float(threshold),
        "positive_rate": float(labels.double().mean()),
        "n": int(labels.numel()),
    }
