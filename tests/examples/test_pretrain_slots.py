"""Runs of examples/pretrain_slots.py on real MultiObjectRearrange frames: train, resume, errors.

The pixel model, DINOSAUR (MAE pre-training of its ViT, then feature reconstruction) and the
recurrent video model, each at tiny sizes.
"""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest
import torch

from torchrl_oc.modules import Dinosaur, VideoSlotModel, load_slot_model
from torchrl_oc.slot_training import slot_masks
from torchrl_oc.transforms import SlotEncoderTransform
from torchrl_oc.utils import ProgressLog
from torchrl_oc.utils.precision import resolve_precision
from torchrl_oc.utils.slot_data import collect_slot_frames, frames_to_float, save_slot_frames

_PATH = Path(__file__).resolve().parents[2] / "examples" / "pretrain_slots.py"
_spec = importlib.util.spec_from_file_location("pretrain_slots", _PATH)
example = importlib.util.module_from_spec(_spec)
sys.modules["pretrain_slots"] = example
_spec.loader.exec_module(example)
_BENCH = Path(__file__).resolve().parents[2] / "benchmarks" / "object_discovery.py"
_bspec = importlib.util.spec_from_file_location("object_discovery", _BENCH)
benchmark = importlib.util.module_from_spec(_bspec)
sys.modules["object_discovery"] = benchmark
_bspec.loader.exec_module(benchmark)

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
    with pytest.raises(ValueError, match="Gaussian initial slots only"):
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
    with pytest.raises(SystemExit):  # argparse: --precision takes auto, bf16 or fp32
        example.main([*base, "--precision", "fp16", "--logdir", str(tmp_path / "f")])
    assert not (tmp_path / "f").exists()


def test_precision_fp32_and_auto_agree_on_this_host(frames_dir, tmp_path):
    """``auto`` resolves to fp32 where bf16 is emulated: the same run, bit for bit."""
    base = [*TINY, "--frames", str(frames_dir), "--steps", "2"]
    a = example.main([*base, "--precision", "fp32", "--logdir", str(tmp_path / "fp32")])
    b = example.main([*base, "--precision", "auto", "--logdir", str(tmp_path / "auto")])
    if resolve_precision("auto") is None:
        assert a["loss"] == b["loss"]
    cfg = json.loads((tmp_path / "auto" / "config.json").read_text())
    assert cfg["precision"] == "auto" and "bf16" not in cfg


def test_dinosaur_pretrains_its_vit_trains_and_benchmarks(frames_dir, tmp_path):
    logdir = tmp_path / "dino"
    final = example.main([*TINY_VIT, "--frames", str(frames_dir), "--steps", "4",
                          "--logdir", str(logdir)])  # fmt: skip
    mae_rows = ProgressLog.read(logdir / "mae_progress.csv")
    assert [r["step"] for r in mae_rows] == [2, 3]  # every --eval-every and at the end
    assert all(torch.isfinite(torch.tensor(r["held_out_loss"])) for r in mae_rows)
    assert [r["step"] for r in ProgressLog.read(logdir / "progress.csv")] == [2, 4]
    assert -1.0 <= final["fg_ari"] <= 1.0 and 0.0 <= final["mbo"] <= 1.0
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
    out = benchmark.main(["--checkpoint", str(logdir / "slots.pt"), "--episodes", "1",
                          "--episode-steps", "3", "--out", str(tmp_path / "bench.json")])  # fmt: skip
    assert out["model"] == "Dinosaur" and out["results_key"] == "dinosaur_model"
    # every target but the compiled latency, measured only with --compiled-latency
    assert set(out["targets"]) == set(benchmark.TARGETS) - {"latency_ms_compiled"}
    assert out["results"]["dinosaur_model"]["mae_steps"] == 3
    assert "dinosaur_model_recurrent" in out["results"]
    assert 1 / 3 - 1e-6 <= out["results"]["dinosaur_model"]["mask_max_mean"] <= 1.0
    assert out["results"]["ground_truth_masks"]["mask_max_mean"] == 1.0
    assert (tmp_path / "bench.png").stat().st_size > 0


def test_dinosaur_resume_continues_exactly(frames_dir, tmp_path):
    common = [*TINY_VIT, "--frames", str(frames_dir), "--steps", "6"]
    example.main([*common, "--logdir", str(tmp_path / "straight")])
    example.main([*common, "--logdir", str(tmp_path / "split"), "--stop-at", "2"])
    assert not (tmp_path / "split" / "slots.pt").exists()
    with pytest.raises(FileExistsError, match="--resume"):
        example.main([*common, "--logdir", str(tmp_path / "split")])
    example.main([*common, "--logdir", str(tmp_path / "split"), "--resume"])
    a, _ = load_slot_model(tmp_path / "straight" / "slots.pt")
    b, _ = load_slot_model(tmp_path / "split" / "slots.pt")
    for (name, pa), pb in zip(a.state_dict().items(), b.state_dict().values()):
        assert torch.equal(pa, pb), name
    rows_a = ProgressLog.read(tmp_path / "straight" / "progress.csv")
    rows_b = ProgressLog.read(tmp_path / "split" / "progress.csv")
    assert [r["loss"] for r in rows_a] == [r["loss"] for r in rows_b]


def test_a_given_vit_checkpoint_skips_mae(frames_dir, tmp_path):
    example.main([*TINY_VIT, "--frames", str(frames_dir), "--steps", "2",
                  "--logdir", str(tmp_path / "first")])  # fmt: skip
    vit = tmp_path / "first" / "vit.pt"
    args = [*TINY_VIT, "--frames", str(frames_dir), "--steps", "2", "--vit-checkpoint", str(vit)]
    example.main([*args, "--logdir", str(tmp_path / "second")])
    assert not (tmp_path / "second" / "mae_progress.csv").exists()
    a, _ = load_slot_model(tmp_path / "first" / "slots.pt")
    b, _ = load_slot_model(tmp_path / "second" / "slots.pt")
    for (name, pa), pb in zip(a.extractor.state_dict().items(), b.extractor.state_dict().values()):
        assert torch.equal(pa, pb), name
    with pytest.raises(FileNotFoundError, match="vit_checkpoint"):
        example.main([*TINY_VIT, "--frames", str(frames_dir), "--vit-checkpoint",
                      str(tmp_path / "none.pt"), "--logdir", str(tmp_path / "third")])  # fmt: skip
    assert not (tmp_path / "third").exists()


def test_video_model_trains_on_clips_and_resumes(frames_dir, tmp_path):
    common = [*TINY_VIT, "--model", "video", "--clip-length", "3", "--mixer-blocks", "1",
              "--frames", str(frames_dir), "--steps", "4"]  # fmt: skip
    final = example.main([*common, "--logdir", str(tmp_path / "straight")])
    assert -1.0 <= final["video_fg_ari"] <= 1.0
    model, meta = load_slot_model(tmp_path / "straight" / "slots.pt")
    assert isinstance(model, VideoSlotModel) and meta["config"]["clip_length"] == 3
    rows = ProgressLog.read(tmp_path / "straight" / "progress.csv")
    assert rows[0]["images_per_s"] > 0 and torch.isfinite(torch.tensor(rows[-1]["loss"]))
    example.main([*common, "--logdir", str(tmp_path / "split"), "--stop-at", "2"])
    example.main([*common, "--logdir", str(tmp_path / "split"), "--resume"])
    b, _ = load_slot_model(tmp_path / "split" / "slots.pt")
    for (name, pa), pb in zip(model.state_dict().items(), b.state_dict().values()):
        assert torch.equal(pa, pb), name
    with pytest.raises(ValueError, match="clip_length"):
        example.main([*common, "--clip-length", "1", "--logdir", str(tmp_path / "bad")])


def test_benchmark_keeps_the_timings_of_the_file_it_replaces(tmp_path):
    out = tmp_path / "object_discovery.json"
    assert benchmark.latency_history(out, "pixel_model") == []  # no earlier file
    earlier = {"written": "2026-01-01", "latency_ms": 11.0}
    old = {
        "results_key": "pixel_model",
        "results": {"pixel_model": {"latency_ms": 9.0, "latency_load_average": 1.5, "fg_ari": 0.9}},
        "latency_history": [earlier],
    }
    out.write_text(json.dumps(old))  # no "written", outside git: undated
    assert benchmark.latency_history(out, "pixel_model") == [
        earlier,
        {"written": None, "latency_ms": 9.0, "latency_load_average": 1.5},
    ]
    assert benchmark.latency_history(out, "dinosaur_model") == []  # another model's timings
