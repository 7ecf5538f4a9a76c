"""End-to-end runs of examples/pretrain_slots.py (as a user runs it) on real MultiObjectRearrange
frames: the pixel model (collection, training, resume), DINOSAUR (MAE pre-training of its ViT,
then feature reconstruction, and its benchmark) and the video model, each at tiny sizes. The
pieces (config, presets, trainer, run-folder checks) are tested in tests/slot_training/."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from torchrl_oc.modules import Dinosaur, VideoSlotModel, load_slot_model
from torchrl_oc.slot_training import DISCOVERY_TARGETS, PROGRESS_COLUMNS, slot_masks
from torchrl_oc.transforms import SlotEncoderTransform
from torchrl_oc.utils import ProgressLog
from torchrl_oc.utils.slot_data import frames_to_float

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "examples" / "pretrain_slots.py"
BENCHMARK = ROOT / "benchmarks" / "object_discovery.py"

TINY = [
    "--image-size", "32", "--num-slots", "3", "--slot-dim", "8", "--hidden", "8",
    "--decoder-hidden", "8", "--decoder-layers", "2", "--batch-size", "4",
    "--decoder", "pixel_mlp", "--sample-pixels", "32", "--warmup-steps", "2", "--eval-every", "2", "--no-progress",
]  # fmt: skip
#: DINOSAUR at tiny sizes: a 1-block ViT with 4x4 patches (an 8x8 grid of 32x32 frames)
TINY_VIT = [
    "--model", "dinosaur", "--slot-init", "gaussian", "--image-size", "32", "--num-slots", "3",
    "--slot-dim", "8", "--patch-size", "4", "--vit-dim", "16", "--vit-heads", "2",
    "--vit-depth", "1", "--mae-steps", "3", "--mae-batch-size", "4", "--mae-decoder-dim", "16",
    "--decoder-hidden", "16", "--decoder-layers", "1", "--batch-size", "4", "--warmup-steps", "2",
    "--eval-every", "2", "--no-progress",
]  # fmt: skip


def run(script: Path, *args: str, ok: bool = True) -> subprocess.CompletedProcess:
    """``python SCRIPT ARGS`` (one torch thread); ``ok``: it must succeed (else it must fail)."""
    proc = subprocess.run(
        [sys.executable, str(script), *args],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    assert (proc.returncode == 0) == ok, proc.stderr[-4000:]
    return proc


def same_weights(a: torch.nn.Module, b: torch.nn.Module) -> None:
    for (name, pa), pb in zip(a.state_dict().items(), b.state_dict().values()):
        assert torch.equal(pa, pb), name


def test_collects_trains_and_saves_a_loadable_checkpoint(tmp_path):
    logdir = tmp_path / "run"
    i = TINY.index("--decoder")
    tiny_default = TINY[:i] + TINY[i + 4 :]  # the default decoder, mean_colour, on whole frames
    run(EXAMPLE, *tiny_default, "--n-objects", "1", "2", "--train-episodes", "1",
        "--eval-episodes", "1", "--episode-steps", "3", "--steps", "4", "--logdir", str(logdir))  # fmt: skip
    rows = ProgressLog.read(logdir / "progress.csv")
    assert [r["step"] for r in rows] == [2, 4]
    assert list(rows[0]) == list(PROGRESS_COLUMNS)
    final = rows[-1]
    for key in ("fg_ari", "mbo", "mse", "puck_mse", "loss"):
        assert torch.isfinite(torch.tensor(final[key])), key
    assert -1.0 <= final["fg_ari"] <= 1.0 and 0.0 <= final["mbo"] <= 1.0
    model, meta = load_slot_model(logdir / "slots.pt")
    assert meta["steps"] == 4 and meta["config"]["num_slots"] == 3
    assert meta["config"]["total_steps"] == 4 and "logdir" not in meta["config"]
    assert meta["eval"]["puck_mse"] == pytest.approx(final["puck_mse"])
    out = model(torch.rand(2, 3, 32, 32))
    assert out.masks.shape == (2, 3, 32, 32)
    assert (logdir / "slots.png").stat().st_size > 0
    # the collected frames were saved with the run: training and held-out episodes differ
    assert (logdir / "train.pt").exists() and (logdir / "eval.pt").exists()
    config = json.loads((logdir / "config.json").read_text())
    assert (
        config["steps"] == 4 and config["n_objects"] == [1, 2] and config["logdir"] == str(logdir)
    )


def test_resume_continues_exactly(frames_dir, tmp_path):
    common = [*TINY, "--frames", str(frames_dir), "--steps", "6"]
    run(EXAMPLE, *common, "--logdir", str(tmp_path / "straight"))
    run(EXAMPLE, *common, "--logdir", str(tmp_path / "split"), "--stop-at", "2")
    assert not (tmp_path / "split" / "slots.pt").exists()  # stopped early: no final model yet
    refused = run(EXAMPLE, *common, "--logdir", str(tmp_path / "split"), ok=False)
    assert "pass --resume" in refused.stderr
    run(EXAMPLE, *common, "--logdir", str(tmp_path / "split"), "--resume")
    a, _ = load_slot_model(tmp_path / "straight" / "slots.pt")
    b, _ = load_slot_model(tmp_path / "split" / "slots.pt")
    same_weights(a, b)
    rows_a = ProgressLog.read(tmp_path / "straight" / "progress.csv")
    rows_b = ProgressLog.read(tmp_path / "split" / "progress.csv")
    assert [r["loss"] for r in rows_a] == [r["loss"] for r in rows_b]


def test_a_bad_option_is_refused_before_anything_is_written(frames_dir, tmp_path):
    proc = run(EXAMPLE, *TINY, "--frames", str(frames_dir), "--model", "dinosaur",
               "--logdir", str(tmp_path / "a"), ok=False)  # fmt: skip
    assert proc.returncode == 2 and "Gaussian initial slots only" in proc.stderr
    assert not (tmp_path / "a").exists()


def test_dinosaur_pretrains_its_vit_trains_and_benchmarks(frames_dir, tmp_path):
    logdir = tmp_path / "dino"
    run(EXAMPLE, *TINY_VIT, "--frames", str(frames_dir), "--steps", "4", "--logdir", str(logdir))
    mae_rows = ProgressLog.read(logdir / "mae_progress.csv")
    assert [r["step"] for r in mae_rows] == [2, 3]  # every --eval-every and at the end
    assert all(torch.isfinite(torch.tensor(r["held_out_loss"])) for r in mae_rows)
    rows = ProgressLog.read(logdir / "progress.csv")
    assert [r["step"] for r in rows] == [2, 4]
    assert -1.0 <= rows[-1]["fg_ari"] <= 1.0 and 0.0 <= rows[-1]["mbo"] <= 1.0
    model, meta = load_slot_model(logdir / "slots.pt")
    assert isinstance(model, Dinosaur) and meta["mae"]["step"] == 3
    # the frozen ViT in the slot model is the MAE-pre-trained one saved as vit.pt
    vit = torch.load(logdir / "vit.pt", weights_only=True)
    for name, value in model.extractor.vit.state_dict().items():
        assert torch.equal(value, vit[name]), name
    images = frames_to_float(torch.randint(0, 255, (2, 32, 32, 3), dtype=torch.uint8))
    masks, recon = slot_masks(model, images)  # patch masks upsampled to the frame
    assert masks.shape == (2, 3, 32, 32) and recon.shape == (2, 3, 32, 32)
    assert torch.allclose(masks.sum(1), torch.ones(2, 32, 32), atol=1e-5)
    transform = SlotEncoderTransform.from_checkpoint(logdir / "slots.pt")
    assert transform.mask_size == (8, 8)
    assert transform.encode(torch.zeros(32, 32, 3, dtype=torch.uint8))["mask"].shape == (3, 8, 8)
    assert (logdir / "slots.png").stat().st_size > 0

    # a given ViT checkpoint skips MAE pre-training: the same extractor
    second = tmp_path / "second"
    run(EXAMPLE, *TINY_VIT, "--frames", str(frames_dir), "--steps", "2",
        "--vit-checkpoint", str(logdir / "vit.pt"), "--logdir", str(second))  # fmt: skip
    assert not (second / "mae_progress.csv").exists()
    same_weights(model.extractor, load_slot_model(second / "slots.pt")[0].extractor)

    bench = tmp_path / "bench.json"
    run(BENCHMARK, "--checkpoint", str(logdir / "slots.pt"), "--episodes", "1",
        "--episode-steps", "3", "--out", str(bench))  # fmt: skip
    out = json.loads(bench.read_text())
    assert out["model"] == "Dinosaur" and out["results_key"] == "dinosaur_model"
    # every target but the compiled latency, measured only with --compiled-latency
    assert set(out["targets"]) == set(DISCOVERY_TARGETS) - {"latency_ms_compiled"}
    assert out["results"]["dinosaur_model"]["mae_steps"] == 3
    assert "dinosaur_model_recurrent" in out["results"]
    assert 1 / 3 - 1e-6 <= out["results"]["dinosaur_model"]["mask_max_mean"] <= 1.0
    assert out["results"]["ground_truth_masks"]["mask_max_mean"] == 1.0
    assert out["latency_history"] == []  # no earlier file at --out
    assert (tmp_path / "bench.png").stat().st_size > 0


@pytest.mark.slow  # four more runs; the trainer's resume is tested in tests/slot_training/
def test_dinosaur_resume_continues_exactly(frames_dir, tmp_path):
    common = [*TINY_VIT, "--frames", str(frames_dir), "--steps", "6"]
    run(EXAMPLE, *common, "--logdir", str(tmp_path / "straight"))
    run(EXAMPLE, *common, "--logdir", str(tmp_path / "split"), "--stop-at", "2")
    assert not (tmp_path / "split" / "slots.pt").exists()
    run(EXAMPLE, *common, "--logdir", str(tmp_path / "split"), "--resume")
    a, _ = load_slot_model(tmp_path / "straight" / "slots.pt")
    b, _ = load_slot_model(tmp_path / "split" / "slots.pt")
    same_weights(a, b)


@pytest.mark.slow  # the video model's training and resume are tested in tests/slot_training/
def test_video_model_trains_on_clips_and_resumes(frames_dir, tmp_path):
    common = [*TINY_VIT, "--model", "video", "--clip-length", "3", "--mixer-blocks", "1",
              "--frames", str(frames_dir), "--steps", "4"]  # fmt: skip
    run(EXAMPLE, *common, "--logdir", str(tmp_path / "straight"))
    model, meta = load_slot_model(tmp_path / "straight" / "slots.pt")
    assert isinstance(model, VideoSlotModel) and meta["config"]["clip_length"] == 3
    assert -1.0 <= meta["eval"]["video_fg_ari"] <= 1.0
    run(EXAMPLE, *common, "--logdir", str(tmp_path / "split"), "--stop-at", "2")
    run(EXAMPLE, *common, "--logdir", str(tmp_path / "split"), "--resume")
    same_weights(model, load_slot_model(tmp_path / "split" / "slots.pt")[0])
