"""torchrl_oc.modules."""

from torchrl_oc.modules.transition_model import GaussianTransitionModel

__all__ = ["GaussianTransitionModel"]
