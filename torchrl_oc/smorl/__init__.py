"""torchrl_oc.smorl: goal sampling, matching reward, relabelling and sub-goal composition (SMORL).

Also the pieces of a SMORL run that ``examples/smorl.py`` composes: its config
(:class:`SMORLConfig`), learner (:class:`SMORLAgent`), envs and collector
(:mod:`torchrl_oc.smorl.builders`) and evaluation (:class:`SMORLEvaluator`).
"""

from torchrl_oc.smorl.agent import NonFiniteLossError, SMORLAgent, init_networks
from torchrl_oc.smorl.attempts import at_rim, attempt_stats, common_point, summarize
from torchrl_oc.smorl.builders import (
    GOAL_POOL_SIZE,
    make_collector,
    make_flat_env,
    pretrain_data,
    smorl_env_kwargs,
    train_env_factory,
)
from torchrl_oc.smorl.composer import PROTOCOLS, SubgoalComposer, arm_subgoal
from torchrl_oc.smorl.config import SMORLConfig, check_config, parse_config
from torchrl_oc.smorl.env import SLOT_PRESENCE, make_slot_transform, make_smorl_env
from torchrl_oc.smorl.evaluator import SMORLEvaluator
from torchrl_oc.smorl.goal_sampler import SMORLGoalSampler, sample_slot_goals
from torchrl_oc.smorl.goal_space import GoalSpaceDensity, UniformGoalBox
from torchrl_oc.smorl.matching_reward import MatchingReward
from torchrl_oc.smorl.multi_seed import ratio_curve, run_budget, seed_runs, summarize_groups
from torchrl_oc.smorl.relabel import FUTURE, IMAGINED, ORIGINAL, SMORLRelabeler
from torchrl_oc.smorl.replay_buffer import SMORLReplayBuffer
from torchrl_oc.smorl.saved_run import load_run_agent, load_run_config
from torchrl_oc.smorl.update_profiling import (
    compare_loss_gradients,
    fill_replay_buffer,
    loss_gradients,
    ms_per_call,
    write_update_results,
)

__all__ = [
    "FUTURE",
    "GOAL_POOL_SIZE",
    "IMAGINED",
    "ORIGINAL",
    "PROTOCOLS",
    "SLOT_PRESENCE",
    "GoalSpaceDensity",
    "MatchingReward",
    "NonFiniteLossError",
    "SMORLAgent",
    "SMORLConfig",
    "SMORLEvaluator",
    "SMORLGoalSampler",
    "SMORLRelabeler",
    "SMORLReplayBuffer",
    "SubgoalComposer",
    "UniformGoalBox",
    "arm_subgoal",
    "at_rim",
    "attempt_stats",
    "check_config",
    "common_point",
    "compare_loss_gradients",
    "fill_replay_buffer",
    "init_networks",
    "load_run_agent",
    "load_run_config",
    "loss_gradients",
    "make_collector",
    "make_flat_env",
    "make_slot_transform",
    "make_smorl_env",
    "ms_per_call",
    "parse_config",
    "pretrain_data",
    "ratio_curve",
    "run_budget",
    "sample_slot_goals",
    "seed_runs",
    "smorl_env_kwargs",
    "summarize",
    "summarize_groups",
    "train_env_factory",
    "write_update_results",
]
