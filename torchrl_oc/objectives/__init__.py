"""torchrl_oc.objectives."""

from torchrl_oc.objectives.transition import TransitionModelLoss

__all__ = ["TransitionModelLoss"]
