"""Run-directory plumbing of the example scripts: config dataclass -> argparse, logdir, checkpoints.

The examples (``examples/smorl.py``, ``examples/cai_ddpg_her.py``) keep ``config.json``,
``command.txt``, ``progress.csv`` / ``progress.png`` and ``checkpoint/`` in ``--logdir``;
``--resume`` continues a run from its checkpoint and refuses a config that differs in anything
but the options that may change between a run and its resumption.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import sys
from collections.abc import Collection, Mapping
from pathlib import Path
from typing import Any

import torch

from torchrl_oc.utils.cli import parse_dataclass

__all__ = [
    "atomic_save",
    "load_checkpoint",
    "parse_dataclass",
    "portable_path",
    "prepare_logdir",
    "saved_config_argv",
    "save_checkpoint",
]


def _flag_and_kind(field: dataclasses.Field) -> tuple[str, str]:
    """``("--field-name", "int")`` for a dataclass field (its type's name)."""
    kind = field.type if isinstance(field.type, str) else getattr(field.type, "__name__", "")
    return f"--{field.name.replace('_', '-')}", kind


def saved_config_argv(config_cls: type, saved: Mapping[str, str]) -> list[str]:
    """The command line that rebuilds a run's config from its ``config.json`` (``saved``).

    Options newer than the run (absent from ``saved``) are left out, so they take their
    defaults; an empty string value (an unset path) is left out too.

    Examples:
        >>> import dataclasses
        >>> @dataclasses.dataclass
        ... class Cfg:
        ...     steps: int = 10
        ...     progress: bool = True
        ...     encoder: str = ""
        ...     new_option: float = 0.5
        >>> argv = saved_config_argv(Cfg, {"steps": "3", "progress": "False", "encoder": ""})
        >>> argv
        ['--steps', '3', '--no-progress']
        >>> parse_dataclass(Cfg, argv)
        Cfg(steps=3, progress=False, encoder='', new_option=0.5)
    """
    argv = []
    for field in dataclasses.fields(config_cls):
        if field.name not in saved:
            continue
        value = saved[field.name]
        flag, kind = _flag_and_kind(field)
        if kind == "bool":
            argv.append(flag if value == "True" else f"--no-{flag[2:]}")
        elif value != "":
            argv += [flag, value]
    return argv


def prepare_logdir(
    cfg,
    logdir: Path,
    resume: bool,
    resumable: Collection[str],
    legacy: Mapping[str, str] | None = None,
) -> None:
    """Check ``--resume`` against the saved ``config.json``, or refuse to overwrite another run.

    Writes ``config.json`` (every field as a string) and ``command.txt``. Raises
    ``SystemExit`` with the reason (nothing is written then). An option that the saved run
    predates (absent from its ``config.json``) matches when it has the value such runs had:
    ``legacy[option]`` (the behaviour before the option existed, which a later default may no
    longer be) or else its default. A field named ``logdir`` never has to match: a run
    directory may be moved or copied and resumed there (to extend a finished run under a new
    name, for example).

    Examples:
        >>> import dataclasses, json, tempfile
        >>> from pathlib import Path
        >>> @dataclasses.dataclass
        ... class Cfg:
        ...     steps: int = 10
        ...     new_option: str = "off"
        ...     logdir: str = "runs/a"
        >>> run = Path(tempfile.mkdtemp())
        >>> (run / "checkpoint").mkdir()
        >>> (run / "checkpoint" / "state.pt").touch()
        >>> _ = (run / "config.json").write_text(json.dumps({"steps": "10"}))  # an older run
        >>> try:
        ...     prepare_logdir(Cfg(new_option="on"), run, resume=True, resumable=())
        ... except SystemExit as e:
        ...     print(str(e).split("; ")[1])
        differing options (saved, now): {'new_option': (None, 'on')}. Use another --logdir or the saved options.
        >>> try:  # runs before new_option existed behaved as "on": the default no longer does
        ...     prepare_logdir(Cfg(), run, resume=True, resumable=(), legacy={"new_option": "on"})
        ... except SystemExit as e:
        ...     print(str(e).split("; ")[1].split(". ")[0])
        differing options (saved, now): {'new_option': ('on (before the option existed)', 'off')}
        >>> prepare_logdir(Cfg(), run, resume=True, resumable=())  # the default: it resumes
        >>> prepare_logdir(Cfg(logdir="runs/b"), run, resume=True, resumable=())  # a moved run
        >>> try:
        ...     prepare_logdir(Cfg(steps=20), run, resume=True, resumable=())
        ... except SystemExit as e:
        ...     print(str(e).split("; ")[1].split(". ")[0])
        differing options (saved, now): {'steps': ('10', '20')}
    """
    config_path = logdir / "config.json"
    current = {k: str(v) for k, v in dataclasses.asdict(cfg).items()}
    defaults = {
        f.name: str(f.default)
        for f in dataclasses.fields(cfg)
        if f.default is not dataclasses.MISSING
    }
    if resume:
        if not (logdir / "checkpoint" / "state.pt").exists():
            raise SystemExit(f"--resume: no checkpoint in {logdir / 'checkpoint'}.")
        saved = json.loads(config_path.read_text())
        legacy = dict(legacy or {})
        differ = {}
        for k, v in current.items():
            if k in resumable or k == "logdir":
                continue
            if k in saved:
                if saved[k] != v:
                    differ[k] = (saved[k], v)
            elif k in legacy:
                if str(legacy[k]) != v:
                    differ[k] = (f"{legacy[k]} (before the option existed)", v)
            elif defaults.get(k) != v:
                differ[k] = (None, v)
        if differ:
            raise SystemExit(
                f"--resume: {logdir} holds a run of another config; differing options "
                f"(saved, now): {differ}. Use another --logdir or the saved options."
            )
    elif (logdir / "progress.csv").exists():
        raise SystemExit(
            f"{logdir} already holds a run; pass --resume to continue it or pick a new --logdir."
        )
    logdir.mkdir(parents=True, exist_ok=True)
    config_path.write_text(json.dumps(current, indent=2) + "\n")
    (logdir / "command.txt").write_text(" ".join(["python", *sys.argv]) + "\n")


def atomic_save(obj: Any, path: str | Path) -> Path:
    """``torch.save(obj, path)`` through a temporary file, so a killed run never leaves half a file.

    Examples:
        >>> import tempfile, torch
        >>> path = atomic_save({"step": 3}, Path(tempfile.mkdtemp()) / "state.pt")
        >>> torch.load(path)["step"], path.with_name("state.pt.tmp").exists()
        (3, False)
    """
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    tmp.replace(path)
    return path


def save_checkpoint(path: Path, buffers: Mapping[str, Any], state: dict) -> None:
    """Write ``state.pt`` and each replay buffer (``rb.dumps``) to a fresh folder, then swap it in.

    A kill during the write never leaves a half checkpoint. The torch RNG state is saved too.
    """
    tmp = path.with_name(path.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    for name, rb in buffers.items():
        rb.dumps(tmp / name)
    torch.save({**state, "torch_rng": torch.get_rng_state()}, tmp / "state.pt")
    old = path.with_name(path.name + ".old")
    if path.exists():
        path.rename(old)
    tmp.rename(path)
    shutil.rmtree(old, ignore_errors=True)


def load_checkpoint(path: Path, buffers: Mapping[str, Any]) -> dict:
    """Load the buffers saved by :func:`save_checkpoint` and return its state (RNG restored)."""
    state = torch.load(path / "state.pt", weights_only=False)
    for name, rb in buffers.items():
        rb.loads(path / name)
    torch.set_rng_state(state["torch_rng"])
    return state


def portable_path(path: str | Path, root: str | Path | None = None, keep: int = 2) -> str:
    """How a committed results file names ``path``, without this machine's folders.

    Relative to ``root`` (the repository) when it is inside it; else relative to ``$RUNS``
    (the environment variable naming the run root) as ``$RUNS/...`` when it is inside that; else
    ``$RUNS/`` followed by its last ``keep`` parts.

    Examples:
        >>> portable_path("/work/repo/benchmarks/results/x", root="/work/repo")
        'benchmarks/results/x'
        >>> portable_path("/data/runs/cai/all/seed0", root="/work/repo", keep=3)
        '$RUNS/cai/all/seed0'
    """
    path = Path(path).resolve()
    if root is not None:
        try:
            return str(path.relative_to(Path(root).resolve()))
        except ValueError:
            pass
    runs = os.environ.get("RUNS")
    if runs:
        try:
            return "$RUNS/" + str(path.relative_to(Path(runs).resolve()))
        except ValueError:
            pass
    return "$RUNS/" + "/".join(path.parts[-keep:])
