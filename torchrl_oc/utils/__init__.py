"""torchrl_oc.utils: evaluation, run logging and plotting shared by examples and benchmarks."""

from torchrl_oc.utils.evaluation import evaluate_goal_policy
from torchrl_oc.utils.progress import ProgressLog

__all__ = ["ProgressLog", "evaluate_goal_policy"]
