"""Object discovery on the hard scene: MultiObjectRearrange(scene="textured"), held-out episodes.

Issue 31's test of the thesis' chapters 6-7 in miniature: DINOSAUR (Seitzer et al. 2023,
https://arxiv.org/abs/2209.14860) is claimed to discover objects where pixel reconstruction
(Slot Attention, Locatello et al. 2020, https://arxiv.org/abs/2006.15055) fails, and VideoSAUR
(Zadaianchuk et al. 2023, https://arxiv.org/abs/2306.04829) to do better still on video. On fresh
random-policy episodes of the textured scene (2, 3 and 4 pucks, seed 2: neither the training
nor the evaluation episodes of ``examples/pretrain_slots.py``; 64x64, zoom 1.25) it reports,
under ``results``:

- ``block_pattern``: a fixed grid of K one-hot masks (K = 10, rows x columns 2 x 5);
- ``pixel_model``, ``dinosaur``, ``video_model``: the checkpoint given for each
  (``--pixel``, ``--dinosaur``, ``--video``: a ``slots.pt``, or a run folder of
  ``examples/pretrain_slots.py`` whose last ``checkpoint.pt`` is taken when it has no
  ``slots.pt``, e.g. a run stopped by a time limit; ``steps`` says where it stopped).
  A model not given is ``null`` with the reason.

Each model entry holds ``fg_ari`` and ``mbo`` (mean over images, every frame from the same
initial slots, seed 0), ``video_fg_ari`` (mean over episodes; the video model carries its slots
from frame to frame, the others encode each frame from the same initial slots), the scene it was
trained on, its training steps and training images/s (from its ``progress.csv``), and its
encoding speed here (images/s, batch 1, one thread; the 2-core host is shared). Targets of the
issue are in ``targets``. Also writes ``object_discovery_textured.png``: frames, true ids, each
model's argmax masks and the blocks.

Usage::

    python benchmarks/object_discovery_textured.py --pixel benchmarks/results/slots/textured_pixel
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

from torchrl_oc.metrics import fg_ari, mbo, video_fg_ari
from torchrl_oc.modules import load_slot_model, save_slot_model
from torchrl_oc.slot_training import SlotTrainConfig, build_slot_model, slot_masks
from torchrl_oc.utils import ProgressLog
from torchrl_oc.utils.host import host_info
from torchrl_oc.utils.slot_data import collect_slot_frames, frames_to_float

RESULTS = Path(__file__).resolve().parent / "results"
MODELS = ("pixel_model", "dinosaur", "video_model")
TARGETS = {
    "dinosaur.fg_ari": ">= 0.7 and >= pixel_model.fg_ari + 0.2",
    "video_model.video_fg_ari": ">= dinosaur.video_fg_ari + 0.05",
    "encoding_ms_per_frame": "<= 15 (ViT + slots, one core)",
}


def block_masks(k: int, size: int) -> torch.Tensor:
    """``[k, size, size]`` one-hot masks of a fixed grid of blocks (rows x cols = k)."""
    rows = int(math.floor(math.sqrt(k)))
    while k % rows:
        rows -= 1
    cols = k // rows
    r, c = torch.arange(size) * rows // size, torch.arange(size) * cols // size
    return torch.nn.functional.one_hot(r[:, None] * cols + c[None, :], k).permute(2, 0, 1).float()


def checkpoint_from_run(run: Path, out: Path) -> Path:
    """``run/slots.pt``, or the model of ``run/checkpoint.pt`` saved as ``out`` (a run that a
    time limit stopped before its final files; ``steps`` records where)."""
    if (run / "slots.pt").is_file():
        return run / "slots.pt"
    ckpt = torch.load(run / "checkpoint.pt", weights_only=False)
    args = ckpt["args"]
    fields = {f for f in SlotTrainConfig.__dataclass_fields__ if f not in ("total_steps",)}
    kw = {k: v for k, v in args.items() if k in fields}
    kw["encoder_strides"] = tuple(kw["encoder_strides"])
    kw["vit_checkpoint"] = ""  # the weights are in the checkpoint
    cfg = SlotTrainConfig(total_steps=args["steps"], **kw)
    model = build_slot_model(cfg, args["image_size"])
    model.load_state_dict(ckpt["model"])
    row = ckpt["rows"][-1]
    return save_slot_model(
        out, model, config=cfg.__dict__, args=args, steps=ckpt["step"],
        eval={k: row[k] for k in ("fg_ari", "mbo", "video_fg_ari", "mse", "puck_mse")},
        camera_zoom=args["camera_zoom"], robot_rgba=args["robot_rgba"],
        scene=args.get("scene", "plain"), scene_seed=args.get("scene_seed", 0),
        stopped_early=f"at step {ckpt['step']} of {args['steps']} (its last checkpoint)",
    )  # fmt: skip


def train_rate(path: Path) -> float | None:
    """Mean training images/s of the ``progress.csv`` next to a checkpoint."""
    rows = ProgressLog.read(path.parent / "progress.csv") if path.parent.joinpath(
        "progress.csv"
    ).is_file() else []  # fmt: skip
    rates = [r["images_per_s"] for r in rows if r.get("images_per_s")]
    return float(np.mean(rates)) if rates else None


@torch.no_grad()
def encoding_rate(model, images: torch.Tensor, n: int = 40) -> float:
    """Images/s of one frame at a time (batch 1), the first call not counted."""
    flat = images.reshape(-1, *images.shape[-3:])[: n + 1]
    init = model.slot_attention.sample_slots((1,), generator=torch.Generator().manual_seed(0))
    model(flat[:1], init)
    t0 = time.perf_counter()
    for x in flat[1:]:
        model(x[None], init)
    return (len(flat) - 1) / (time.perf_counter() - t0)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    for name in ("pixel", "dinosaur", "video"):
        p.add_argument(f"--{name}", type=Path, default=None, help="slots.pt or a run folder")
    p.add_argument("--episodes", type=int, default=4, help="per puck count (2, 3, 4)")
    p.add_argument("--episode-steps", type=int, default=20)
    p.add_argument("--scene-seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=RESULTS / "object_discovery_textured.json")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    env = {"camera_zoom": 1.25, "scene": "textured", "scene_seed": args.scene_seed}
    frames = collect_slot_frames(
        (2, 3, 4), episodes=args.episodes, steps=args.episode_steps, seed=2, env_kwargs=env
    )
    images, seg = frames_to_float(frames["pixels"]), frames["segmentation"].long()
    size = images.shape[-1]
    block = block_masks(10, size).expand(*images.shape[:2], 10, size, size)
    results = {
        "block_pattern": {
            "fg_ari": float(fg_ari(block, seg).nanmean()),
            "mbo": float(mbo(block, seg).nanmean()),
            "video_fg_ari": float(video_fg_ari(block, seg).nanmean()),
        }
    }
    shown = {"blocks": block}
    given = {"pixel_model": args.pixel, "dinosaur": args.dinosaur, "video_model": args.video}
    for key in MODELS:
        path = given[key]
        if path is None:
            results[key] = {k: None for k in ("fg_ari", "mbo", "video_fg_ari")}
            results[key]["reason"] = "no checkpoint given (none trained on the textured scene yet)"
            continue
        if path.is_dir():
            path = checkpoint_from_run(path, path / "slots.pt")
        path = path.resolve()
        model, meta = load_slot_model(path)
        model.eval()
        masks, _ = slot_masks(model, images, seed=0)
        video = (
            slot_masks(model, images, seed=0, recurrent=True)[0] if key == "video_model" else masks
        )
        results[key] = {
            "fg_ari": float(fg_ari(masks, seg).nanmean()),
            "mbo": float(mbo(masks, seg).nanmean()),
            "video_fg_ari": float(video_fg_ari(video, seg).nanmean()),
            "mask_max_mean": float(masks.max(-3).values.mean()),
            "checkpoint": path.relative_to(RESULTS.parent.parent).as_posix()
            if path.is_relative_to(RESULTS.parent.parent) else path.name,
            "trained_on_scene": meta.get("scene", "plain"),
            "steps": meta.get("steps"),
            "stopped_early": meta.get("stopped_early"),
            "train_images_per_s": train_rate(path),
            "encode_images_per_s": encoding_rate(model, images),
        }  # fmt: skip
        shown[key] = masks
    out = {
        "command": " ".join(
            ["python", f"benchmarks/{Path(__file__).name}", *(argv or sys.argv[1:])]
        ).replace(str(Path.home()), "~"),
        "host": host_info(),
        "env": {**env, "image_size": size, "seed": 2, "n_objects": [2, 3, 4]},
        "held_out": {"episodes": int(frames.shape[0]), "frames": int(frames.numel())},
        "targets": TARGETS,
        "results": results,
    }
    args.out.write_text(json.dumps(out, indent=1))
    figure(args.out.with_suffix(".png"), images, seg, shown)
    return out


def figure(path: Path, images, seg, shown: dict, n_show: int = 6) -> None:
    import matplotlib
    from matplotlib.figure import Figure

    pal = np.array([matplotlib.colormaps["tab10"](i)[:3] for i in range(10)])
    e, t = images.shape[:2]
    pick = [(i, (3 * i) % t) for i in np.linspace(0, e - 1, n_show).astype(int)]
    rows = [("input", None), ("true ids", None), *shown.items()]
    fig = Figure(figsize=(1.5 * n_show, 1.5 * len(rows)))
    axes = fig.subplots(len(rows), n_show, squeeze=False)
    for j, (i, s) in enumerate(pick):
        for r, (title, masks) in enumerate(rows):
            ax = axes[r, j]
            if r == 0:
                ax.imshow(images[i, s].permute(1, 2, 0).numpy())
            elif r == 1:
                ax.imshow(pal[seg[i, s].numpy() % 10] * (seg[i, s] > 0).numpy()[..., None])
            else:
                ax.imshow(pal[masks[i, s].argmax(0).numpy() % 10], interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            if j == 0:
                ax.set_ylabel(title, fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=80)


if __name__ == "__main__":
    print(json.dumps(main()["results"], indent=1))
