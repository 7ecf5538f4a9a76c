"""Command lines of the example scripts, built from their config dataclasses (with tyro).

One ``--flag`` per dataclass field; ``--help`` prints each field's docstring, its default and its
choices (a ``typing.Literal`` field). ``bool`` fields become ``--flag / --no-flag``. A
``--preset NAME`` first replaces the defaults by a named preset's values; flags given after it
(or before it) override those. Presets are data: a JSON file per preset (see
:func:`load_presets`), whose name is the name of the results folder it reproduces.

Examples:
    >>> import dataclasses
    >>> @dataclasses.dataclass
    ... class Cfg:
    ...     steps: int = 10
    ...     '''training steps'''
    ...     progress: bool = True
    ...     '''show a progress bar'''
    >>> parse_dataclass(Cfg, ["--steps", "3", "--no-progress"])
    Cfg(steps=3, progress=False)
    >>> presets = {"short": {"description": "a quick run", "config": {"steps": 2}}}
    >>> parse_dataclass(Cfg, ["--preset", "short"], presets=presets)
    Cfg(steps=2, progress=True)
    >>> parse_dataclass(Cfg, ["--preset", "short", "--steps", "5"], presets=presets)
    Cfg(steps=5, progress=True)
"""

from __future__ import annotations

import dataclasses
import json
import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

__all__ = ["field_help", "load_presets", "parse_dataclass", "preset_argv", "split_preset"]


class _ParserShim:
    """What ``check(cfg, parser)`` callbacks use of an argparse parser: ``error(message)``."""

    def __init__(self, prog: str) -> None:
        self.prog = prog

    def error(self, message: str):
        sys.stderr.write(f"usage: {self.prog} [-h] [OPTIONS]\n{self.prog}: error: {message}\n")
        raise SystemExit(2)


def load_presets(directory: str | Path) -> dict[str, dict[str, Any]]:
    """Read every ``NAME.json`` in ``directory`` as the preset ``NAME``.

    Each file holds ``{"description": "...", "config": {field: value, ...}}``, and optionally
    ``"base": "OTHER"``: the preset is then ``OTHER``'s config with its own fields on top (one
    setting changed against a headline preset, without copying the rest). The returned
    ``config`` is the resolved one, and ``base`` is kept.

    Raises:
        ValueError: a file of another shape, an unknown base, or bases that form a cycle.

    Examples:
        >>> import json, tempfile
        >>> folder = Path(tempfile.mkdtemp())
        >>> _ = (folder / "short.json").write_text(json.dumps({"description": "d", "config": {"steps": 2}}))
        >>> _ = (folder / "shorter.json").write_text(
        ...     json.dumps({"description": "e", "base": "short", "config": {"seed": 1}}))
        >>> load_presets(folder)["short"]["config"], load_presets(folder)["shorter"]["config"]
        ({'steps': 2}, {'steps': 2, 'seed': 1})
    """
    raw = {}
    for path in sorted(Path(directory).glob("*.json")):
        data = json.loads(path.read_text())
        if (
            not isinstance(data, dict)
            or not isinstance(data.get("config"), dict)
            or not isinstance(data.get("base", ""), str)
        ):
            raise ValueError(
                f"preset file {path} must hold {{'description': str, 'config': {{field: value}}}}"
                " and optionally 'base': the name of another preset"
            )
        raw[path.stem] = data

    def resolve(name: str, chain: tuple[str, ...]) -> dict[str, Any]:
        data = raw[name]
        base = data.get("base")
        if base is None:
            return dict(data["config"])
        if base not in raw:
            raise ValueError(
                f"preset {name!r} has base {base!r}, which is not a preset in {directory}; "
                f"known: {', '.join(sorted(raw))}"
            )
        if base in chain:
            raise ValueError(f"presets {' -> '.join((*chain, base))} form a cycle of bases")
        return {**resolve(base, (*chain, base)), **data["config"]}

    return {name: {**data, "config": resolve(name, (name,))} for name, data in raw.items()}


def split_preset(argv: list[str]) -> tuple[str | None, list[str]]:
    """Take ``--preset NAME`` (or ``--preset=NAME``) out of ``argv``: ``(NAME or None, rest)``.

    Examples:
        >>> split_preset(["--seed", "1", "--preset", "all", "--resume"])
        ('all', ['--seed', '1', '--resume'])
    """
    name, rest, i = None, [], 0
    while i < len(argv):
        arg = argv[i]
        if arg == "--preset":
            if i + 1 >= len(argv):
                raise SystemExit("--preset needs a NAME")
            name, i = argv[i + 1], i + 2
            continue
        if arg.startswith("--preset="):
            name = arg.split("=", 1)[1]
        else:
            rest.append(arg)
        i += 1
    return name, rest


def preset_argv(preset: Mapping[str, Any]) -> list[str]:
    """The flags that a preset's ``config`` stands for (for ``command.txt`` and docs).

    Examples:
        >>> preset_argv({"config": {"cai_multiplier": 0.25, "progress": False}})
        ['--cai-multiplier', '0.25', '--no-progress']
    """
    argv = []
    for key, value in preset["config"].items():
        flag = "--" + key.replace("_", "-")
        if isinstance(value, bool):
            argv.append(flag if value else "--no-" + flag[2:])
        else:
            argv += [flag, str(value)]
    return argv


def field_help(config_cls: type, name: str) -> str:
    """The help text ``--help`` prints for field ``name`` of ``config_cls`` ("" if none).

    That is the ``tyro.conf.arg(help=...)`` of an ``Annotated`` field type (e.g.
    :data:`torchrl_oc.utils.run_options.NumWorkers`), else the docstring under the field.
    """
    import typing

    import tyro

    hints = typing.get_type_hints(config_cls, include_extras=True)
    for meta in getattr(hints[name], "__metadata__", ()):
        if getattr(meta, "help", None):
            return meta.help
    return tyro._docstrings.get_field_docstring(config_cls, name, ()) or ""


def parse_dataclass(
    config_cls: type,
    argv: list[str] | None = None,
    *,
    description: str | None = None,
    check: Callable[[Any, Any], None] | None = None,
    presets: Mapping[str, Mapping[str, Any]] | None = None,
):
    """Build ``config_cls`` from the command line (tyro), with an optional ``--preset NAME``.

    ``check(cfg, parser)`` may call ``parser.error(message)`` for bad values: the message is
    printed and the process exits with status 2, as argparse does.
    """
    import tyro

    argv = list(sys.argv[1:] if argv is None else argv)
    prog = Path(sys.argv[0]).name or "script"
    name, argv = split_preset(argv)
    default = None
    presets = presets or {}
    if name is not None:
        if name not in presets:
            known = ", ".join(sorted(presets)) or "none"
            _ParserShim(prog).error(f"unknown --preset {name!r}; known presets: {known}")
        fields = {f.name for f in dataclasses.fields(config_cls)}
        unknown = set(presets[name]["config"]) - fields
        if unknown:
            raise ValueError(f"preset {name!r} sets unknown options {sorted(unknown)}")
        default = config_cls(**presets[name]["config"])
    if presets and description is not None and "--preset" not in description:
        lines = [f"  {k}: {v.get('description', '')}" for k, v in sorted(presets.items())]
        description = description + "\n\n--preset NAME (flags override it):\n" + "\n".join(lines)
    cfg = tyro.cli(config_cls, args=argv, default=default, description=description, prog=prog)
    if check is not None:
        check(cfg, _ParserShim(prog))
    return cfg
