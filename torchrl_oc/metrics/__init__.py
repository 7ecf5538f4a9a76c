"""torchrl_oc.metrics: evaluation metrics (influence detection; object discovery to come)."""

from torchrl_oc.metrics.detection import (
    average_precision,
    best_f1,
    detection_metrics,
    precision_recall_curve,
    roc_auc,
    roc_curve,
)

__all__ = [
    "average_precision",
    "best_f1",
    "detection_metrics",
    "precision_recall_curve",
    "roc_auc",
    "roc_curve",
]
