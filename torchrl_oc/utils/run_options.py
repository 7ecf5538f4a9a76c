"""Options every training example has, written once: ``--num-workers``, ``--collector``, ``--logger``.

Each name is a ``typing.Annotated`` type that carries the help text ``--help`` prints (tyro reads
it), so a config dataclass declares the field with its own default and keeps its field order::

    num_workers: NumWorkers = 1
    collector: CollectorKind = "auto"
    logger: LoggerKind = "csv"

:func:`torchrl_oc.utils.cli.field_help` returns the help of a field declared either way.

Examples:
    >>> import dataclasses
    >>> from torchrl_oc.utils.cli import field_help, parse_dataclass
    >>> @dataclasses.dataclass
    ... class RunConfig:
    ...     num_workers: NumWorkers = 1
    ...     collector: CollectorKind = "auto"
    ...     logger: LoggerKind = "csv"
    >>> parse_dataclass(RunConfig, ["--num-workers", "2", "--collector", "ray"])
    RunConfig(num_workers=2, collector='ray', logger='csv')
    >>> field_help(RunConfig, "num_workers")
    'training envs (--collector auto: each in its own process when > 1)'
"""

from __future__ import annotations

from typing import Annotated, Literal

import tyro

__all__ = ["CollectorKind", "LoggerKind", "NumWorkers"]

NumWorkers = Annotated[
    int,
    tyro.conf.arg(help="training envs (--collector auto: each in its own process when > 1)"),
]

CollectorKind = Annotated[
    Literal["auto", "local", "multi", "ray"],
    tyro.conf.arg(
        help="who steps the --num-workers training envs (torchrl_oc.collectors.make_collector): "
        "local (this process), multi (a process each, MultiSyncCollector), ray (a Ray actor "
        "each, on the cluster at RAY_ADDRESS, else on a local cluster of --num-workers CPUs; "
        "needs `pip install torchrl_oc[distributed]`), auto (local for one env, multi for "
        "more); evaluation stays in this process"
    ),
]

LoggerKind = Annotated[
    Literal["csv", "tensorboard", "wandb"],
    tyro.conf.arg(
        help="where the evaluation rows go besides progress.csv (always written, the resumable "
        "record): tensorboard or wandb (offline) mirror each row under logdir/<logger>/ "
        "through torchrl.record.loggers"
    ),
]
