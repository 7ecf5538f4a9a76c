"""torchrl_oc.smorl: goal sampling, matching reward, relabelling and sub-goal composition (SMORL)."""

from torchrl_oc.smorl.composer import PROTOCOLS, SubgoalComposer, arm_subgoal
from torchrl_oc.smorl.env import SLOT_PRESENCE, make_slot_transform, make_smorl_env
from torchrl_oc.smorl.goal_sampler import SMORLGoalSampler, sample_slot_goals
from torchrl_oc.smorl.goal_space import GoalSpaceDensity, UniformGoalBox
from torchrl_oc.smorl.matching_reward import MatchingReward
from torchrl_oc.smorl.relabel import FUTURE, IMAGINED, ORIGINAL, SMORLRelabeler
from torchrl_oc.smorl.replay_buffer import SMORLReplayBuffer

__all__ = [
    "FUTURE",
    "IMAGINED",
    "ORIGINAL",
    "PROTOCOLS",
    "SLOT_PRESENCE",
    "GoalSpaceDensity",
    "MatchingReward",
    "SMORLGoalSampler",
    "SMORLRelabeler",
    "SMORLReplayBuffer",
    "SubgoalComposer",
    "UniformGoalBox",
    "arm_subgoal",
    "make_slot_transform",
    "make_smorl_env",
    "sample_slot_goals",
]
