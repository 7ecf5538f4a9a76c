"""The shared --num-workers / --collector / --logger options: one help text, every example."""

import dataclasses

import pytest

from torchrl_oc.cai.ddpg_her import Config
from torchrl_oc.smorl import SMORLConfig
from torchrl_oc.utils.cli import field_help, parse_dataclass
from torchrl_oc.utils.run_options import CollectorKind, LoggerKind, NumWorkers

SHARED = {"num_workers": NumWorkers, "collector": CollectorKind, "logger": LoggerKind}


@pytest.mark.parametrize("config_cls", [Config, SMORLConfig])
def test_each_example_prints_the_shared_help(config_cls, capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "400")  # rich wraps at the terminal width
    with pytest.raises(SystemExit):
        parse_dataclass(config_cls, ["--help"])
    out = " ".join(capsys.readouterr().out.split())
    for name, kind in SHARED.items():
        text = kind.__metadata__[0].help
        assert field_help(config_cls, name) == text
        assert text in out, name


@pytest.mark.parametrize("config_cls", [Config, SMORLConfig])
def test_shared_options_parse_and_refuse_unknown_choices(config_cls, capsys):
    cfg = parse_dataclass(
        config_cls, ["--num-workers", "2", "--collector", "ray", "--logger", "wandb"]
    )
    assert (cfg.num_workers, cfg.collector, cfg.logger) == (2, "ray", "wandb")
    defaults = {f.name: f.default for f in dataclasses.fields(config_cls)}
    assert (defaults["num_workers"], defaults["collector"], defaults["logger"]) == (
        1,
        "auto",
        "csv",
    )
    with pytest.raises(SystemExit):
        parse_dataclass(config_cls, ["--collector", "slurm"])
    assert "slurm" in capsys.readouterr().err


def test_field_help_reads_docstrings_too():
    @dataclasses.dataclass
    class Cfg:
        steps: int = 3
        """training steps"""
        bare: int = 0

    assert field_help(Config, "variant").startswith("what CAI adds")
    assert field_help(Cfg, "bare") == ""
