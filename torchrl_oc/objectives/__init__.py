"""torchrl_oc.objectives."""

from torchrl_oc.objectives.goal_ddpg import ClippedTD0Estimator, GoalDDPGLoss
from torchrl_oc.objectives.transition import TransitionModelLoss

__all__ = ["ClippedTD0Estimator", "GoalDDPGLoss", "TransitionModelLoss"]
