"""torchrl_oc.utils.cli.load_presets: presets that name a base preset."""

from __future__ import annotations

import json

import pytest

from torchrl_oc.utils.cli import load_presets


def _write(folder, name, config, base=None):
    data = {"description": name, "config": config, **({"base": base} if base else {})}
    (folder / f"{name}.json").write_text(json.dumps(data))


def test_a_base_chain_resolves_with_the_nearest_field_winning(tmp_path):
    _write(tmp_path, "a", {"steps": 2, "seed": 0, "lr": 1.0})
    _write(tmp_path, "b", {"seed": 1}, base="a")
    _write(tmp_path, "c", {"lr": 3.0}, base="b")
    presets = load_presets(tmp_path)
    assert presets["c"]["config"] == {"steps": 2, "seed": 1, "lr": 3.0}
    assert presets["c"]["base"] == "b" and presets["c"]["description"] == "c"
    assert presets["a"]["config"] == {"steps": 2, "seed": 0, "lr": 1.0}  # bases unchanged


def test_unknown_bases_cycles_and_bad_files_are_refused(tmp_path):
    _write(tmp_path, "a", {"steps": 2}, base="nope")
    with pytest.raises(ValueError, match="preset 'a' has base 'nope', which is not a preset"):
        load_presets(tmp_path)
    _write(tmp_path, "a", {"steps": 2}, base="b")
    _write(tmp_path, "b", {"seed": 1}, base="a")
    with pytest.raises(ValueError, match="form a cycle of bases"):
        load_presets(tmp_path)
    (tmp_path / "b.json").write_text(json.dumps({"description": "b", "config": {}, "base": 3}))
    with pytest.raises(ValueError, match="optionally 'base'"):
        load_presets(tmp_path)
