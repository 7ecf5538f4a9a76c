"""torchrl_oc.objectives."""

from torchrl_oc.objectives.combined import CombinedLoss
from torchrl_oc.objectives.feature_reconstruction import FeatureReconstructionLoss
from torchrl_oc.objectives.goal_ddpg import ClippedTD0Estimator, GoalDDPGLoss
from torchrl_oc.objectives.pixel_reconstruction import PixelReconstructionLoss
from torchrl_oc.objectives.slot_transition import SlotTransitionLoss
from torchrl_oc.objectives.soft_update import FlatSoftUpdate
from torchrl_oc.objectives.temporal_similarity import (
    TemporalSimilarityLoss,
    temporal_similarity_targets,
)
from torchrl_oc.objectives.transition import TransitionModelLoss

__all__ = [
    "ClippedTD0Estimator",
    "CombinedLoss",
    "FeatureReconstructionLoss",
    "FlatSoftUpdate",
    "GoalDDPGLoss",
    "PixelReconstructionLoss",
    "SlotTransitionLoss",
    "TemporalSimilarityLoss",
    "TransitionModelLoss",
    "temporal_similarity_targets",
]
