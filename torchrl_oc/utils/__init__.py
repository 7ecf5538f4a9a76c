"""torchrl_oc.utils: evaluation, run logging, precision, host records and tensordict helpers shared by examples and benchmarks."""

from torchrl_oc.utils.evaluation import evaluate_goal_policy
from torchrl_oc.utils.host import host_info, host_summary
from torchrl_oc.utils.loggers import LOGGERS, make_logger
from torchrl_oc.utils.precision import PRECISIONS, autocast_dtype, bf16_supported, resolve_precision
from torchrl_oc.utils.progress import ProgressLog
from torchrl_oc.utils.run_options import CollectorKind, LoggerKind, NumWorkers
from torchrl_oc.utils.tensordict import child_tensordict, set_child

__all__ = [
    "CollectorKind",
    "LOGGERS",
    "LoggerKind",
    "NumWorkers",
    "PRECISIONS",
    "ProgressLog",
    "autocast_dtype",
    "bf16_supported",
    "child_tensordict",
    "evaluate_goal_policy",
    "host_info",
    "host_summary",
    "make_logger",
    "resolve_precision",
    "set_child",
]
