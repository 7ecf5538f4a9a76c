"""Object discovery on held-out MultiObjectRearrange episodes: block baseline vs a slot model.

Thesis ch. 6-7 (Slot Attention, Locatello et al. 2020, https://arxiv.org/abs/2006.15055) and the
SMORL encoder's needs (Zadaianchuk et al. 2021, https://arxiv.org/abs/2011.14381). On fresh
random-policy episodes with 2, 3 and 4 pucks (seed 2: neither the training nor the evaluation
episodes of ``examples/pretrain_slots.py``) it reports, for a block-pattern baseline (a fixed
grid of masks), one slot-model checkpoint and the ground-truth masks (a reference). The model's
numbers are reported under ``pixel_model`` (the committed pixel slot model, the default
checkpoint), ``dinosaur_model`` (DINOSAUR, Seitzer et al. 2023,
https://arxiv.org/abs/2209.14860: its patch masks upsampled bilinearly to the image) or
``video_model``, after the class the checkpoint holds (``model`` in the JSON):

- FG-ARI and mBO per image, and per video: every frame encoded from the same initial slots
  (``pixel_model``, the transform's default) or with the slots carried from frame to frame
  (``pixel_model_recurrent``); ``where`` and ``what`` below use the video masks;
- ``where`` error: pixels between each visible puck's centroid in the segmentation and the
  centroid of its best-IoU slot mask (``slot_where``, the transform's definition);
- ``what`` re-identification: over all pairs (t, t + k), k = 1..T-1, of one episode, the share
  of (pair, puck) in which the slot nearest by ``what`` (``slot_what``: mask-weighted mean input
  colour) at t + k to the puck's slot at t is the puck's slot at t + k (``what_reid``), and the
  share of pairs where that holds for every puck (``what_reid_all``), and ``what_reid`` over
  the (pair, puck) only where the puck moved more than 3 pixels (``what_reid_moved``: the
  random policy seldom pushes a puck, and a static puck is re-identified even by fixed blocks),
  and ``what_reid`` with the nearest slot taken among the slots the transform reports
  ``present`` only (``what_reid_present``: SMORL's matching reward never matches an absent
  slot; the target is checked on this one). ``what`` is the transform's default (each pixel
  for its argmax slot); ``what_reid_soft_masks`` and ``what_reid_present_soft_masks`` give
  the same with ``what`` from the soft masks (``what_masks="soft"``);
- ``mask_max_mean``: the mean over pixels of the largest slot mask (1 for one-hot masks,
  1 / K for masks that do not decide between the K slots);
- the same image metrics for initial-slot seeds 0-4 (``init_seeds``; the transform's default
  is seed 0): a model with Gaussian initial slots groups differently per draw, one with learned
  queries (``slot_init="learned"``) does not, and is evaluated once;
- training throughput (images/s, one thread, from the training run and measured here; for
  DINOSAUR on the frozen ViT features, computed once before training as the example does) and
  the encoding latency per 64x64 frame of ``SlotEncoderTransform`` (batch 1, one thread; with
  ``--compiled-latency`` also of ``SlotEncoderTransform(compile=True)``, its compile time, and
  the eager figure again right after it, under the same load; the 1-min load average is
  recorded, since the 2 cores are shared).

Usage::

    python benchmarks/object_discovery.py --compiled-latency       # writes the files below
    python benchmarks/object_discovery.py --checkpoint runs/slots/pixel/slots.pt --episodes 2
    python benchmarks/object_discovery.py --checkpoint benchmarks/results/slots/dinosaur/slots.pt \
        --out benchmarks/results/object_discovery_dinosaur.json

The timings depend on the host and its load: a rerun keeps those of the file it replaces under
``latency_history`` (with the date each was written), so figures from several machines stay side
by side.

Writes ``benchmarks/results/object_discovery.json`` and ``object_discovery.png`` (examples and
the FG-ARI learning curve, from the ``progress.csv`` next to the checkpoint).
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import json
import math
import os
import platform
import time
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict

from torchrl_oc.metrics import fg_ari, mbo, video_fg_ari, video_mbo
from torchrl_oc.modules import load_slot_model
from torchrl_oc.slot_training import (
    DISCOVERY_TARGETS,
    SlotTrainConfig,
    background_image,
    latency_history,
    prepare_training_data,
    sample_batch,
    slot_masks,
    targets_met,
    train_loss,
)
from torchrl_oc.transforms import SlotEncoderTransform, slot_what, slot_where
from torchrl_oc.utils import ProgressLog
from torchrl_oc.utils.host import host_info
from torchrl_oc.utils.slot_data import collect_slot_frames, frames_to_float

RESULTS = Path(__file__).resolve().parent / "results"


def block_masks(k: int, size: int) -> torch.Tensor:
    """``[k, size, size]`` one-hot masks of a fixed grid of blocks (rows x cols = k)."""
    rows = int(math.floor(math.sqrt(k)))
    while k % rows:
        rows -= 1
    cols = k // rows
    r = torch.arange(size) * rows // size
    c = torch.arange(size) * cols // size
    ids = r[:, None] * cols + c[None, :]
    return torch.nn.functional.one_hot(ids, k).permute(2, 0, 1).float()


def true_masks(seg: torch.Tensor, n_max: int) -> torch.Tensor:
    """One-hot ``[..., n_max + 2, H, W]`` masks of the segmentation ids (the reference slots)."""
    return torch.nn.functional.one_hot(seg.long(), n_max + 2).movedim(-1, -3).float()


#: a slot is present when its mask covers this share of the image (the transform's default)
PRESENT_THRESHOLD = inspect.signature(SlotEncoderTransform).parameters["present_threshold"].default
#: the results key of each checkpoint's model class
MODEL_KEYS = {
    "SlotAutoencoder": "pixel_model",
    "SlotSegmenter": "pixel_model",
    "Dinosaur": "dinosaur_model",
    "VideoSlotModel": "video_model",
}
#: the numbers reported per initial-slot seed
SEED_METRICS = ("fg_ari", "mbo", "video_fg_ari", "where_error_px", "what_reid_present")


def where_and_what(
    masks: torch.Tensor, images: torch.Tensor, seg: torch.Tensor, n: torch.Tensor, hard=True
):
    """``where`` error (px) per visible puck and ``what`` re-identification over frame pairs.

    Args:
        masks: ``[E, T, K, H, W]``; images ``[E, T, 3, H, W]``; seg ``[E, T, H, W]``; n ``[E]``.
        hard: ``what`` as the transform computes it by default (``slot_what(..., hard=True)``)
            or from the soft masks.
    """
    e, t, k, h, w = masks.shape
    where = slot_where(masks)[..., :2]  # [E, T, K, 2] = (x, y) in [-1, 1]
    what = slot_what(masks, images, hard=hard)  # [E, T, K, 3]
    hard = torch.nn.functional.one_hot(masks.argmax(2), k).movedim(-1, 2).bool()
    where_hard = slot_where(hard.float())[..., :2]
    ys = (torch.arange(h) + 0.5) / h * 2 - 1
    xs = (torch.arange(w) + 0.5) / w * 2 - 1
    errors, errors_hard, hits, all_hits, moved_hits, present_hits = [], [], [], [], [], []
    present = masks.mean((-2, -1)) >= PRESENT_THRESHOLD  # [E, T, K]
    for i in range(e):
        matched = torch.full((t, int(n[i])), -1)
        centre = torch.zeros(t, int(n[i]), 2)
        for p in range(1, int(n[i]) + 1):
            puck = seg[i] == p  # [T, H, W]
            area = puck.sum((-2, -1))
            inter = (hard[i] & puck[:, None]).sum((-2, -1))
            union = (hard[i] | puck[:, None]).sum((-2, -1))
            best = (inter / union.clamp_min(1)).argmax(-1)  # [T]
            for s in range(t):
                if area[s] == 0:  # occluded by the arm
                    continue
                matched[s, p - 1] = best[s]
                cy = (puck[s].float().sum(1) * ys).sum() / area[s]
                cx = (puck[s].float().sum(0) * xs).sum() / area[s]
                centre[s, p - 1] = torch.stack((cx, cy))
                for out, wh in ((errors, where), (errors_hard, where_hard)):
                    dx, dy = (wh[i, s, best[s]] - centre[s, p - 1]).unbind()
                    # pixels: [-1, 1] spans w (x) and h (y) pixels
                    out.append(float(torch.hypot(dx * w / 2, dy * h / 2)))
        for s in range(t):
            for u in range(s + 1, t):
                ok = []
                for p in range(int(n[i])):
                    a, b = int(matched[s, p]), int(matched[u, p])
                    if a < 0 or b < 0:
                        continue
                    dist = (what[i, u] - what[i, s, a]).norm(dim=-1)
                    nearest = int(dist.argmin())
                    ok.append(nearest == b)
                    # among the slots the transform reports present (what SMORL matches)
                    present_hits.append(
                        int(dist.masked_fill(~present[i, u], math.inf).argmin()) == b
                    )
                    shift = (centre[u, p] - centre[s, p]) * torch.tensor([w / 2, h / 2])
                    if float(shift.norm()) > 3.0:  # the puck moved by more than 3 pixels
                        moved_hits.append(nearest == b)
                if ok:
                    hits += ok
                    all_hits.append(all(ok))
    return {
        "where_error_px": float(np.mean(errors)),
        "where_error_px_median": float(np.median(errors)),
        "where_error_px_p90": float(np.percentile(errors, 90)),
        "where_within_2px": float(np.mean(np.asarray(errors) <= 2.0)),
        "where_error_px_hard_masks": float(np.mean(errors_hard)),
        "what_reid": float(np.mean(hits)),
        "what_reid_present": float(np.mean(present_hits)),
        "what_reid_all": float(np.mean(all_hits)),
        "what_reid_moved": float(np.mean(moved_hits)) if moved_hits else float("nan"),
        "what_reid_moved_pairs": len(moved_hits),
    }


def scores(image_masks, video_masks, images, seg, n) -> dict:
    out = {
        "fg_ari": float(fg_ari(image_masks, seg).nanmean()),
        "mbo": float(mbo(image_masks, seg).nanmean()),
        "video_fg_ari": float(video_fg_ari(video_masks, seg).nanmean()),
        "video_mbo": float(video_mbo(video_masks, seg).nanmean()),
        # how decided the masks are: 1 for one-hot masks, 1 / K for uniform ones
        "mask_max_mean": float(image_masks.max(-3).values.mean()),
    }
    out.update(where_and_what(video_masks, images, seg, n))
    soft = where_and_what(video_masks, images, seg, n, hard=False)
    out["what_reid_soft_masks"] = soft["what_reid"]
    out["what_reid_present_soft_masks"] = soft["what_reid_present"]
    by_n = {}
    for count in sorted(set(n.tolist())):
        sel = n == count
        by_n[str(count)] = {
            "fg_ari": float(fg_ari(image_masks[sel], seg[sel]).nanmean()),
            "mbo": float(mbo(image_masks[sel], seg[sel]).nanmean()),
        }
    out["by_n_objects"] = by_n
    return out


def latency_ms(transform, frame: torch.Tensor, repeats: int = 50) -> float:
    td = TensorDict({"pixels": frame}, [])
    for _ in range(5):
        transform._call(td.clone())
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        transform._call(td.clone())
        times.append(time.perf_counter() - t0)
    return 1000 * float(np.median(times))


def train_throughput(model, meta, pixels, steps: int = 5) -> float:
    """Training images/s of the checkpoint's config on uint8 frames ``[..., H, W, 3]``."""
    fields = {f.name for f in dataclasses.fields(SlotTrainConfig)}
    config = {k: v for k, v in meta["config"].items() if k in fields}
    config["encoder_strides"] = tuple(config["encoder_strides"])
    config["vit_checkpoint"] = ""  # the weights are the checkpoint's own
    cfg = SlotTrainConfig(**config)
    model = model.train()
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.Adam(params, lr=0.0)  # lr 0: the weights stay as loaded
    bg = background_image(pixels)
    if cfg.model == "video":  # clips of the first episodes
        data = prepare_training_data(model, pixels[:, : cfg.clip_length], bg, cfg)
    else:
        data = prepare_training_data(model, pixels.reshape(-1, *pixels.shape[-3:])[:64], bg, cfg)
    batch = sample_batch(data, cfg, torch.Generator().manual_seed(0))
    images = batch.numel()
    times = []
    for _ in range(steps + 1):
        t0 = time.perf_counter()
        loss = train_loss(model, batch, bg, cfg)
        opt.zero_grad()
        loss.backward()
        opt.step()
        times.append(time.perf_counter() - t0)
    model.eval()
    return images / float(np.median(times[1:]))


def figure(path, images, seg, model_masks, block, curve, n_show=6, label="pixel model"):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pal = np.array([matplotlib.colormaps["tab10"](i)[:3] for i in range(10)])
    e, t = images.shape[:2]
    pick = [(i, (3 * i) % t) for i in np.linspace(0, e - 1, n_show).astype(int)]
    fig = plt.figure(figsize=(2 * n_show, 9))
    rows = [("input", None), ("true ids", None), (label, model_masks), ("blocks", block)]
    for j, (i, s) in enumerate(pick):
        for r, (title, masks) in enumerate(rows):
            ax = fig.add_subplot(5, n_show, r * n_show + j + 1)
            if r == 0:
                ax.imshow(images[i, s].permute(1, 2, 0).numpy())
            elif r == 1:
                ax.imshow(pal[seg[i, s].numpy() % 10] * (seg[i, s] > 0).numpy()[..., None])
            else:
                ax.imshow(pal[masks[i, s].argmax(0).numpy() % 10])
            ax.set_xticks([])
            ax.set_yticks([])
            if j == 0:
                ax.set_ylabel(title)
    ax = fig.add_subplot(5, 1, 5)
    if curve:
        ax.plot([r["step"] for r in curve], [r["fg_ari"] for r in curve], "o-", label="FG-ARI")
        ax.plot([r["step"] for r in curve], [r["mbo"] for r in curve], "s-", label="mBO")
        ax.axhline(0.9, ls="--", c="gray", lw=0.8)
        ax.set_xlabel("training step")
        ax.legend()
    ax.set_title("held-out FG-ARI / mBO during training")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", type=Path, default=RESULTS / "slots" / "slots.pt")
    p.add_argument("--episodes", type=int, default=4, help="held-out episodes per puck count")
    p.add_argument("--episode-steps", type=int, default=40)
    p.add_argument("--out", type=Path, default=RESULTS / "object_discovery.json")
    p.add_argument(
        "--compiled-latency",
        action="store_true",
        help="also time SlotEncoderTransform(compile=True) (torch.compile: minutes to compile)",
    )
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    model, meta = load_slot_model(args.checkpoint)
    size = meta["build_kwargs"]["image_size"][0]
    env_kwargs = {"image_size": size, "camera_zoom": meta.get("camera_zoom", 1.0)}
    if meta.get("robot_rgba") is not None:  # the scenes the encoder was trained on
        env_kwargs["robot_rgba"] = tuple(meta["robot_rgba"])
    if meta.get("scene", "plain") != "plain":
        env_kwargs.update(scene=meta["scene"], scene_seed=meta.get("scene_seed", 0))
    frames = collect_slot_frames(
        (2, 3, 4), episodes=args.episodes, steps=args.episode_steps, seed=2, env_kwargs=env_kwargs
    )
    images = frames_to_float(frames["pixels"])
    seg = frames["segmentation"].long()
    n = frames["n_objects"][:, 0]
    k = meta["build_kwargs"]["num_slots"]

    results = {}
    block = block_masks(k, size).expand(*images.shape[:2], k, size, size)
    results["block_pattern"] = scores(block, block, images, seg, n)
    gt = true_masks(seg, 4)
    results["ground_truth_masks"] = scores(gt, gt, images, seg, n)
    key = MODEL_KEYS.get(meta["model"], "model")
    # the transform's default: every frame encoded from the same initial slots (seed 0)
    image_masks, _ = slot_masks(model, images, seed=0)
    results[key] = scores(image_masks, image_masks, images, seg, n)
    # how much the numbers depend on the initial slots (a Gaussian draw, unless init="learned")
    learned = getattr(model.slot_attention, "init", "gaussian") == "learned"
    seeds = {}
    for seed in range(1 if learned else 5):
        masks_s = image_masks if seed == 0 else slot_masks(model, images, seed=seed)[0]
        r = scores(masks_s, masks_s, images, seg, n)
        seeds[str(seed)] = {m: r[m] for m in SEED_METRICS}
    results[key]["init_seeds"] = seeds
    results[key]["slot_init"] = "learned" if learned else "gaussian"
    # recurrent: the slots of frame t start from those of frame t - 1
    video_masks, _ = slot_masks(model, images, seed=0, recurrent=True)
    results[key + "_recurrent"] = scores(image_masks, video_masks, images, seg, n)

    curve_path = args.checkpoint.parent / "progress.csv"
    curve = ProgressLog.read(curve_path) if curve_path.exists() else []
    transform = SlotEncoderTransform.from_checkpoint(args.checkpoint)
    frame = frames["pixels"][0, 0]
    results[key]["latency_ms"] = latency_ms(transform, frame)
    results[key]["latency_load_average"] = os.getloadavg()[0]
    if args.compiled_latency:
        compiled = SlotEncoderTransform.from_checkpoint(args.checkpoint, compile=True)
        t0 = time.perf_counter()
        compiled._call(TensorDict({"pixels": frame}, []))
        results[key]["compile_s"] = time.perf_counter() - t0
        results[key]["latency_ms_compiled"] = latency_ms(compiled, frame)
        # the eager figure again, right after, under the same load
        results[key]["latency_ms_eager_after"] = latency_ms(transform, frame)
    results[key]["train_images_per_s_measured"] = train_throughput(model, meta, frames["pixels"])
    if curve:
        results[key]["train_images_per_s_run"] = float(np.mean([r["images_per_s"] for r in curve]))
        results[key]["train_wall_time_s"] = curve[-1]["wall_time_s"]
    mae_path = args.checkpoint.parent / "mae_progress.csv"  # DINOSAUR's ViT pre-training
    if mae_path.exists():
        mae_rows = ProgressLog.read(mae_path)
        results[key]["mae_steps"] = mae_rows[-1]["step"]
        results[key]["mae_wall_time_s"] = mae_rows[-1]["wall_time_s"]
        results[key]["mae_held_out_loss"] = mae_rows[-1]["held_out_loss"]
    targets = targets_met(results[key], DISCOVERY_TARGETS)
    out = {
        "checkpoint": str(args.checkpoint.relative_to(RESULTS.parent.parent))
        if args.checkpoint.is_relative_to(RESULTS.parent.parent)
        else str(args.checkpoint),
        "model": meta["model"],
        "results_key": key,
        "steps": meta.get("steps"),
        "config": meta.get("config"),
        "held_out": {
            "n_objects": [2, 3, 4],
            "episodes_per_count": args.episodes,
            "episode_steps": args.episode_steps,
            "seed": 2,
            **env_kwargs,
        },
        "results": results,
        "targets": targets,
        "learning_curve": [
            {"step": r["step"], "fg_ari": r["fg_ari"], "mbo": r["mbo"], "puck_mse": r["puck_mse"]}
            for r in curve
        ],
        "host": host_info(),
        "machine": {"threads": 1, "processor": platform.processor() or platform.machine()},
        "written": time.strftime("%Y-%m-%d"),
        "latency_history": latency_history(args.out, key),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2))
    label = key.replace("_", " ")
    figure(args.out.with_suffix(".png"), images, seg, image_masks, block, curve, label=label)
    print(json.dumps({"results": results, "targets": targets}, indent=2))
    return out


if __name__ == "__main__":
    main()
