"""torchrl_oc.metrics: evaluation metrics (influence detection, object discovery)."""

from torchrl_oc.metrics.detection import (
    average_precision,
    best_f1,
    detection_metrics,
    precision_recall_curve,
    roc_auc,
    roc_curve,
)
from torchrl_oc.metrics.fg_ari import fg_ari, video_fg_ari
from torchrl_oc.metrics.mbo import mbo, video_mbo

__all__ = [
    "average_precision",
    "best_f1",
    "detection_metrics",
    "fg_ari",
    "mbo",
    "precision_recall_curve",
    "roc_auc",
    "roc_curve",
    "video_fg_ari",
    "video_mbo",
]
