"""Runs of examples/pretrain_slots.py on real MultiObjectRearrange frames: train, resume, errors."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest
import torch

from torchrl_oc.modules import load_slot_model
from torchrl_oc.utils import ProgressLog
from torchrl_oc.utils.slot_data import collect_slot_frames, save_slot_frames

_PATH = Path(__file__).resolve().parents[2] / "examples" / "pretrain_slots.py"
_spec = importlib.util.spec_from_file_location("pretrain_slots", _PATH)
example = importlib.util.module_from_spec(_spec)
sys.modules["pretrain_slots"] = example
_spec.loader.exec_module(example)

TINY = [
    "--image-size", "32", "--num-slots", "3", "--slot-dim", "8", "--hidden", "8",
    "--decoder-hidden", "8", "--decoder-layers", "2", "--batch-size", "4",
    "--decoder", "pixel_mlp", "--sample-pixels", "32", "--warmup-steps", "2", "--eval-every", "2", "--no-progress",
]  # fmt: skip


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def frames_dir(tmp_path_factory):
    """Real frames (1 and 2 pucks, 32x32), collected once for the runs that pass --frames."""
    path = tmp_path_factory.mktemp("frames")
    kw = {"image_size": 32}
    save_slot_frames(
        path / "train.pt", collect_slot_frames((1, 2), episodes=2, steps=4, env_kwargs=kw)
    )
    save_slot_frames(
        path / "eval.pt", collect_slot_frames((1, 2), episodes=1, steps=3, seed=1, env_kwargs=kw)
    )
    return path


def test_collects_trains_and_saves_a_loadable_checkpoint(tmp_path):
    logdir = tmp_path / "run"
    i = TINY.index("--decoder")
    tiny_default = TINY[:i] + TINY[i + 4 :]  # the default decoder, mean_colour, on whole frames
    final = example.main(
        [*tiny_default, "--n-objects", "1", "2", "--train-episodes", "1", "--eval-episodes", "1",
         "--episode-steps", "3", "--steps", "4", "--logdir", str(logdir)]
    )  # fmt: skip
    rows = ProgressLog.read(logdir / "progress.csv")
    assert [r["step"] for r in rows] == [2, 4]
    assert list(rows[0]) == list(example.COLUMNS)
    for key in ("fg_ari", "mbo", "mse", "puck_mse", "loss"):
        assert torch.isfinite(torch.tensor(final[key])), key
    assert -1.0 <= final["fg_ari"] <= 1.0 and 0.0 <= final["mbo"] <= 1.0
    model, meta = load_slot_model(logdir / "slots.pt")
    assert meta["steps"] == 4 and meta["config"]["num_slots"] == 3
    assert meta["eval"]["puck_mse"] == pytest.approx(final["puck_mse"])
    out = model(torch.rand(2, 3, 32, 32))
    assert out.masks.shape == (2, 3, 32, 32)
    assert (logdir / "slots.png").stat().st_size > 0
    # the collected frames were saved with the run: training and held-out episodes differ
    assert (logdir / "train.pt").exists() and (logdir / "eval.pt").exists()
    assert json.loads((logdir / "config.json").read_text())["steps"] == 4


def test_training_reduces_the_loss(frames_dir, tmp_path):
    args = [*TINY, "--frames", str(frames_dir), "--steps", "30", "--eval-every", "15",
            "--lr", "3e-3", "--logdir", str(tmp_path / "run")]  # fmt: skip
    example.main(args)
    rows = ProgressLog.read(tmp_path / "run" / "progress.csv")
    assert rows[-1]["loss"] < rows[0]["loss"]


def test_resume_continues_exactly(frames_dir, tmp_path):
    common = [*TINY, "--frames", str(frames_dir), "--steps", "6"]
    example.main([*common, "--logdir", str(tmp_path / "straight")])
    example.main([*common, "--logdir", str(tmp_path / "split"), "--stop-at", "2"])
    assert not (tmp_path / "split" / "slots.pt").exists()  # stopped early: no final model yet
    example.main([*common, "--logdir", str(tmp_path / "split"), "--resume"])
    a, _ = load_slot_model(tmp_path / "straight" / "slots.pt")
    b, _ = load_slot_model(tmp_path / "split" / "slots.pt")
    for (name, pa), pb in zip(a.state_dict().items(), b.state_dict().values()):
        assert torch.equal(pa, pb), name
    rows_a = ProgressLog.read(tmp_path / "straight" / "progress.csv")
    rows_b = ProgressLog.read(tmp_path / "split" / "progress.csv")
    assert [r["loss"] for r in rows_a] == [r["loss"] for r in rows_b]


def test_bad_input(frames_dir, tmp_path):
    base = [*TINY, "--frames", str(frames_dir), "--steps", "2"]
    with pytest.raises(NotImplementedError, match="not implemented yet"):
        example.main([*base, "--model", "dinosaur", "--logdir", str(tmp_path / "a")])
    with pytest.raises(ValueError, match="fg_fraction"):
        example.main([*base, "--fg-fraction", "2", "--logdir", str(tmp_path / "b")])
    with pytest.raises(ValueError, match="sample_pixels > 0 needs decoder='pixel_mlp'"):
        example.main([*base, "--decoder", "broadcast8", "--logdir", str(tmp_path / "c")])
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        example.main([*base, "--resume", "--logdir", str(tmp_path / "d")])
    with pytest.raises(FileNotFoundError, match="lacks train.pt"):
        example.main([*TINY, "--frames", str(tmp_path), "--logdir", str(tmp_path / "e")])
    assert not any((tmp_path / name).exists() for name in "abcd")  # nothing half-written
    example.main([*base, "--logdir", str(tmp_path / "run")])
    with pytest.raises(FileExistsError, match="--resume"):
        example.main([*base, "--logdir", str(tmp_path / "run")])
    with pytest.raises(ValueError, match="differ"):
        example.main([*base, "--lr", "5e-3", "--resume", "--logdir", str(tmp_path / "run")])
