"""``--logger {csv,tensorboard,wandb}``: mirror a run's progress rows to a torchrl logger.

``progress.csv`` (:class:`~torchrl_oc.utils.progress.ProgressLog`) stays the resumable record of
every run; with ``tensorboard`` or ``wandb`` each row is also written, one scalar per numeric
column, through ``torchrl.record.loggers`` (``get_logger``) into ``<logdir>/<kind>/``.

Examples:
    >>> import tempfile
    >>> from pathlib import Path
    >>> make_logger("csv", Path(tempfile.mkdtemp()), "run") is None  # progress.csv only
    True
"""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Literal

__all__ = ["LOGGERS", "make_logger"]

LOGGERS = ("csv", "tensorboard", "wandb")
"""The values of the examples' ``--logger``."""

_PACKAGES = {"tensorboard": "tensorboard", "wandb": "wandb"}


def make_logger(
    kind: Literal["csv", "tensorboard", "wandb"], logdir: str | Path, experiment_name: str
):
    """A torchrl ``Logger`` writing under ``logdir/<kind>``, or ``None`` for ``csv``.

    Raises a ``ValueError`` for an unknown kind and an ``ImportError`` naming the package to
    install when the logger's library is missing (checked before anything is written).
    """
    if kind not in LOGGERS:
        raise ValueError(f"--logger must be one of {', '.join(LOGGERS)}, got {kind!r}")
    if kind == "csv":
        return None
    package = _PACKAGES[kind]
    if importlib.util.find_spec(package) is None:
        raise ImportError(f"--logger {kind} needs the {package} package: pip install {package}")
    from torchrl.record.loggers import get_logger

    logdir = Path(logdir) / kind
    logdir.mkdir(parents=True, exist_ok=True)
    kwargs = {"offline": True, "save_dir": str(logdir)} if kind == "wandb" else {}
    return get_logger(kind, logger_name=str(logdir), experiment_name=experiment_name, **kwargs)
