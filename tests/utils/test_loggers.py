"""utils.loggers + ProgressLog: --logger tensorboard mirrors the progress rows."""

from __future__ import annotations

import pytest

from torchrl_oc.cai.ddpg_her import Config as CAIConfig
from torchrl_oc.smorl.config import SMORLConfig
from torchrl_oc.utils import ProgressLog
from torchrl_oc.utils.cli import parse_dataclass
from torchrl_oc.utils.loggers import LOGGERS, make_logger


def _scalars(folder):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    files = list(folder.rglob("events.out.tfevents*"))
    assert files, f"no event file under {folder}"
    acc = EventAccumulator(str(files[0].parent))
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def test_tensorboard_gets_every_numeric_column_at_the_step(tmp_path):
    logger = make_logger("tensorboard", tmp_path, "run")
    log = ProgressLog(
        tmp_path / "progress.csv", ["episodes", "success_rate", "loss"], logger=logger
    )
    log.append({"episodes": 100, "success_rate": 0.25, "loss": None})  # not a number: skipped
    log.append({"episodes": 200, "success_rate": 0.5, "loss": 1.5})
    logger.experiment.flush()
    scalars = _scalars(tmp_path / "tensorboard")
    assert set(scalars) == {"success_rate", "loss"}  # the step column is the step
    assert scalars["success_rate"] == [(100, 0.25), (200, 0.5)]
    assert scalars["loss"] == [(200, 1.5)]
    assert ProgressLog.read(tmp_path / "progress.csv")[1]["success_rate"] == 0.5


def test_csv_is_progress_csv_only_and_bad_input(tmp_path):
    assert LOGGERS == ("csv", "tensorboard", "wandb")
    assert make_logger("csv", tmp_path, "run") is None
    assert not (tmp_path / "csv").exists()
    with pytest.raises(ValueError, match="--logger must be one of csv, tensorboard, wandb"):
        make_logger("mlflow", tmp_path, "run")
    with pytest.raises(ValueError, match="step_column 'steps' is not one of"):
        ProgressLog(tmp_path / "p.csv", ["episodes"], step_column="steps")


@pytest.mark.parametrize("config", [CAIConfig, SMORLConfig])
def test_examples_take_the_flag(config):
    assert parse_dataclass(config, ["--logger", "tensorboard"]).logger == "tensorboard"
    with pytest.raises(SystemExit):
        parse_dataclass(config, ["--logger", "nope"])
