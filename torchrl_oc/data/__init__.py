"""torchrl_oc.data: replay-buffer helpers (HER with fixes, goal rewards)."""

from torchrl_oc.data.goal_reward import GoalReachedReward
from torchrl_oc.data.her import HERReplayBuffer

__all__ = ["GoalReachedReward", "HERReplayBuffer"]
