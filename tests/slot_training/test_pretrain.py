"""A slot pre-training run's pieces: SlotPretrainConfig (flags, presets, refusals), the run-folder
checks, the frames, the resumable SlotTrainer and the object-discovery report's record."""

from __future__ import annotations

import dataclasses
import inspect
import json
import re
import shlex
from pathlib import Path

import pytest
import torch

from torchrl_oc.modules import load_slot_model
from torchrl_oc.slot_training import (
    SlotPretrainConfig,
    SlotTrainConfig,
    SlotTrainer,
    build_slot_model,
    latency_history,
    load_or_collect_frames,
    parse_pretrain_config,
    pretrain_mae,
    resume_checkpoint,
    targets_met,
)
from torchrl_oc.utils.cli import load_presets, parse_dataclass
from torchrl_oc.utils.precision import resolve_precision

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "benchmarks" / "results" / "slots"
PRESETS = load_presets(ROOT / "examples" / "presets" / "pretrain_slots")
#: options of config.json that name where a run was, not what it was
PLACES = {"logdir", "frames", "vit_checkpoint", "progress", "resume", "stop_at"}

TINY = dict(image_size=32, num_slots=3, slot_dim=8, hidden=8, decoder_hidden=8,
            decoder_layers=2, batch_size=4, warmup_steps=2)  # fmt: skip
TINY_VIT = dict(model="dinosaur", slot_init="gaussian", image_size=32, num_slots=3, slot_dim=8,
                patch_size=4, vit_dim=16, vit_heads=2, vit_depth=1, mae_steps=3, mae_batch_size=4,
                mae_decoder_dim=16, decoder_hidden=16, decoder_layers=1, batch_size=4,
                warmup_steps=2)  # fmt: skip


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _committed_commands() -> dict[str, list[str]]:
    """The flags of every ``pretrain_slots.py`` line of a committed command.txt, by --logdir."""
    out = {}
    for path in sorted(RESULTS.parent.rglob("command.txt")):
        for line in path.read_text().splitlines():
            if line.startswith("python examples/pretrain_slots.py "):
                argv = shlex.split(line)[2:]
                out[argv[argv.index("--logdir") + 1]] = argv
    return out


def _same_options(cfg: SlotPretrainConfig, saved: dict, skip=frozenset()) -> None:
    args = cfg.run_args()
    shared = set(args) & set(saved) - skip
    assert len(shared) >= 20
    for key in sorted(shared):
        assert args[key] == saved[key], key


def test_committed_command_lines_parse_to_the_options_they_recorded():
    """Every committed results folder's config.json (written by the argparse version of the
    script) is what its command line parses to now."""
    commands = _committed_commands()
    saved = [json.loads(p.read_text()) for p in sorted(RESULTS.rglob("config.json"))]
    assert len(saved) >= 8
    for stored in saved:
        argv = commands[stored["logdir"]]
        _same_options(parse_dataclass(SlotPretrainConfig, argv), stored)


def test_every_preset_is_a_committed_run_with_its_options():
    """A preset is named as its results folder under benchmarks/results/slots/ and means what
    that run's config.json recorded (but where it read its frames and ViT from), options added
    since included, and builds the model of the folder's slots.pt."""
    folders = {"slots": RESULTS, **{p.name: p for p in RESULTS.iterdir() if p.is_dir()}}
    assert {"slots", "fetch_look", "dinosaur", "video", "textured_pixel"} <= set(PRESETS)
    for name, preset in PRESETS.items():
        assert preset["description"]
        stored = json.loads((folders[name] / "config.json").read_text())
        if "bf16" in stored:  # recorded before --precision: autocast only with --bf16
            stored["precision"] = "bf16" if stored.pop("bf16") else "fp32"
        stored.setdefault("slot_init", "gaussian")  # before --slot-init: sampled initial slots
        cfg = parse_pretrain_config(["--preset", name, "--logdir", "runs/x"], presets=PRESETS)
        _same_options(cfg, stored, skip=PLACES)
        if "vit_checkpoint" in preset["config"]:  # the committed copy of the run's ViT
            assert (ROOT / cfg.vit_checkpoint).is_file()
        _, meta = load_slot_model(folders[name] / "slots.pt")
        built = build_slot_model(cfg.train_config(), cfg.image_size).build_kwargs
        for key in set(built) & set(meta["build_kwargs"]):
            assert built[key] == meta["build_kwargs"][key], (name, key)


def test_help_prints_each_flag_with_its_docstring_default_and_choices(capsys):
    with pytest.raises(SystemExit):
        parse_pretrain_config(["--help"], presets=PRESETS, description="Pre-train.")
    text = re.sub(r"[\s│]+", " ", capsys.readouterr().out)
    assert "--robot-rgba" in text and "draw the robot in this one colour" in text
    assert "--steps INT training steps" in text and "(default: 3000)" in text
    assert "{plain,textured}" in text and "{pixel,dinosaur,video}" in text
    assert "--logdir PATH" in text and "(required)" in text and "--total-steps" not in text
    assert all(f"{name}:" in text for name in PRESETS)


def test_every_config_field_has_a_docstring():
    for cls in (SlotTrainConfig, SlotPretrainConfig):
        lines = inspect.getsource(cls).splitlines()
        fields = [i for i, line in enumerate(lines) if re.match(r"    \w+: .+ = ", line)]
        own = [f for f in dataclasses.fields(cls) if f.name in cls.__dict__["__annotations__"]]
        assert len(fields) == len(own)
        assert all(lines[i + 1].strip().startswith('"""') for i in fields)


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--model", "dinosaur"], "Gaussian initial slots only"),
        (["--fg-fraction", "2"], "fg_fraction"),
        (["--decoder", "broadcast8", "--sample-pixels", "32"], "sample_pixels > 0 needs"),
        (["--precision", "fp16"], "fp16"),
        (["--eval-every", "0"], "eval_every"),
        (["--n-objects", "2", "5"], "n_objects"),
        (["--model", "video", "--slot-init", "gaussian", "--clip-length", "1"], "clip_length"),
        (["--vit-checkpoint", "none.pt", "--model", "dinosaur", "--slot-init", "gaussian"],
         "vit_checkpoint"),
        (["--frames", "."], "lacks train.pt"),
        (["--preset", "nope"], "unknown --preset"),
        ([], "--logdir"),
    ],
)  # fmt: skip
def test_a_bad_option_exits_with_the_reason(flags, message, tmp_path, capsys):
    logdir = [] if not flags else ["--logdir", str(tmp_path / "run")]
    with pytest.raises(SystemExit) as exit_:
        parse_pretrain_config([*flags, *logdir], presets=PRESETS)
    assert exit_.value.code == 2 and message in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_a_config_built_in_code_follows_steps_and_is_checked():
    cfg = SlotPretrainConfig(logdir="runs/x", steps=7, encoder_strides=[1, 2], n_objects=[2])
    assert cfg.total_steps == 7 and cfg.encoder_strides == (1, 2) and cfg.logdir == Path("runs/x")
    assert dataclasses.replace(cfg, steps=9).train_config().total_steps == 9
    assert type(cfg.train_config()) is SlotTrainConfig
    with pytest.raises(ValueError, match="logdir is required"):
        SlotPretrainConfig().check()
    assert cfg.env_kwargs() == {"image_size": 64, "camera_zoom": 1.25}
    assert SlotPretrainConfig(scene="textured", scene_seed=3).env_kwargs()["scene_seed"] == 3


def test_the_run_folder_is_checked_before_anything_is_written(frames_dir, tmp_path):
    """A new run over an old one, --resume of nothing, and --resume with other options are
    refused; a run stopped during MAE pre-training resumes there (no slot-model state yet)."""
    cfg = SlotPretrainConfig(**TINY_VIT, frames=frames_dir, logdir=tmp_path / "run", steps=4)
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        resume_checkpoint(dataclasses.replace(cfg, resume=True))
    assert resume_checkpoint(cfg) is None  # a new run
    train, held_out = load_or_collect_frames(cfg)
    pixels = train["pixels"].reshape(-1, 32, 32, 3)
    stopped = pretrain_mae(
        pixels, cfg.train_config(), cfg.logdir, eval_every=2, stop_at=2, run_args=cfg.run_args()
    )
    assert stopped is None and (cfg.logdir / "mae_checkpoint.pt").exists()
    with pytest.raises(FileExistsError, match="pass --resume"):
        resume_checkpoint(cfg)
    with pytest.raises(ValueError, match=r"differ.*\['lr'\]"):
        resume_checkpoint(dataclasses.replace(cfg, resume=True, lr=5e-3))
    # RESUMABLE options may change; the MAE stage resumes itself
    assert resume_checkpoint(dataclasses.replace(cfg, resume=True, eval_every=1)) is None


def test_frames_are_read_collected_and_checked(frames_dir, tmp_path):
    cfg = SlotPretrainConfig(**TINY, frames=frames_dir, logdir=tmp_path / "a")
    train, held_out = load_or_collect_frames(cfg)
    assert train.batch_size == (4, 4) and held_out.batch_size == (2, 3)
    with pytest.raises(ValueError, match="pass --image-size 32"):
        load_or_collect_frames(dataclasses.replace(cfg, image_size=64))
    with pytest.raises(FileNotFoundError, match="lacks train.pt"):
        load_or_collect_frames(dataclasses.replace(cfg, frames=tmp_path))
    fresh = SlotPretrainConfig(**TINY, n_objects=(1,), train_episodes=1, eval_episodes=1,
                               episode_steps=2, logdir=tmp_path / "b")  # fmt: skip
    fresh.logdir.mkdir()
    train, held_out = load_or_collect_frames(fresh)  # collected and saved with the run
    assert train.batch_size == (1, 2) and (fresh.logdir / "train.pt").exists()
    again, _ = load_or_collect_frames(fresh)  # a resumed run reads them back
    assert torch.equal(again["pixels"], train["pixels"])


@pytest.mark.parametrize(
    "kw",
    [
        dict(TINY, decoder="pixel_mlp", sample_pixels=32),
        dict(TINY),  # the default: mean_colour on whole frames
        TINY_VIT,
        dict(TINY_VIT, model="video", clip_length=3, mixer_blocks=1),
    ],
    ids=["pixel_mlp", "mean_colour", "dinosaur", "video"],
)
def test_the_trainer_continues_exactly_from_its_state(kw, frames_dir, tmp_path):
    cfg = SlotPretrainConfig(**kw, frames=frames_dir, logdir=tmp_path, steps=6).train_config()
    train, _ = load_or_collect_frames(SlotPretrainConfig(**kw, frames=frames_dir, logdir=tmp_path))
    straight = SlotTrainer(cfg, train["pixels"])
    losses = [straight.train_step()[0] for _ in range(6)]
    split = SlotTrainer(cfg, train["pixels"])
    first = [split.train_step()[0] for _ in range(2)]
    state = split.state_dict()
    resumed = SlotTrainer(cfg, train["pixels"])
    resumed.load_state_dict(state)
    assert resumed.step == 2
    assert first + [resumed.train_step()[0] for _ in range(4)] == losses
    for (name, a), b in zip(
        straight.model.state_dict().items(), resumed.model.state_dict().values()
    ):
        assert torch.equal(a, b), name
    assert all(torch.isfinite(torch.tensor(losses)))


def test_training_reduces_the_loss(frames_dir, tmp_path):
    kw = dict(TINY, decoder="pixel_mlp", sample_pixels=32, lr=3e-3, steps=30)
    cfg = SlotPretrainConfig(**kw, frames=frames_dir, logdir=tmp_path)
    train, _ = load_or_collect_frames(cfg)
    trainer = SlotTrainer(cfg.train_config(), train["pixels"])
    losses = [trainer.train_step()[0] for _ in range(30)]
    assert sum(losses[-10:]) < sum(losses[:10])


def test_precision_fp32_and_auto_agree_on_this_host(frames_dir, tmp_path):
    """``auto`` resolves to fp32 where bf16 is emulated: the same steps, bit for bit."""
    cfg = SlotPretrainConfig(**TINY, frames=frames_dir, logdir=tmp_path)
    train, _ = load_or_collect_frames(cfg)
    runs = {}
    for precision in ("fp32", "auto"):
        trainer = SlotTrainer(dataclasses.replace(cfg, precision=precision), train["pixels"])
        runs[precision] = [trainer.train_step()[0] for _ in range(2)]
    if resolve_precision("auto") is None:
        assert runs["fp32"] == runs["auto"]
    assert cfg.run_args()["precision"] == "auto" and "bf16" not in cfg.run_args()


def test_the_report_keeps_the_timings_of_the_file_it_replaces(tmp_path):
    out = tmp_path / "object_discovery.json"
    assert latency_history(out, "pixel_model") == []  # no earlier file
    earlier = {"written": "2026-01-01", "latency_ms": 11.0}
    old = {
        "results_key": "pixel_model",
        "results": {"pixel_model": {"latency_ms": 9.0, "latency_load_average": 1.5, "fg_ari": 0.9}},
        "latency_history": [earlier],
    }
    out.write_text(json.dumps(old))  # no "written", outside git: undated
    assert latency_history(out, "pixel_model") == [
        earlier,
        {"written": None, "latency_ms": 9.0, "latency_load_average": 1.5},
    ]
    assert latency_history(out, "dinosaur_model") == []  # another model's timings
    met = targets_met({"fg_ari": 0.95, "where_error_px": 2.5, "other": 1.0})
    assert met == {
        "fg_ari": {"target": ">= 0.9", "value": 0.95, "met": True},
        "where_error_px": {"target": "<= 2.0", "value": 2.5, "met": False},
    }
