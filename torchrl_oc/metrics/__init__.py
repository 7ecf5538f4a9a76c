"""torchrl_oc.metrics: evaluation metrics (influence detection, object discovery, multi-seed statistics)."""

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
from torchrl_oc.metrics.seeds import interval_estimates, seed_statistics

__all__ = [
    "average_precision",
    "best_f1",
    "detection_metrics",
    "fg_ari",
    "interval_estimates",
    "mbo",
    "precision_recall_curve",
    "roc_auc",
    "roc_curve",
    "seed_statistics",
    "video_fg_ari",
    "video_mbo",
]
