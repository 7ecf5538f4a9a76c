"""Check DINOSAUR's machinery on features that separate the objects by construction.

DINOSAUR (Seitzer et al. 2023, https://arxiv.org/abs/2209.14860) groups frozen patch features
with Slot Attention and reconstructs them with an MLP patch decoder, whose masks segment the
image. Before self-supervised features get the blame for a low FG-ARI, this trains the same
:class:`~torchrl_oc.modules.Dinosaur` (``torchrl_oc.slot_training``: the example's config,
data, loss, schedule and evaluation; only the features differ) on features known to separate
the objects:

- ``onehot``: each patch's share of every segmentation id (background, pucks 1-4, robot;
  6 ids) times a fixed random ``[6, F]`` matrix with unit rows, plus ``--position`` times a
  sinusoidal code of the patch's row and column (a ViT's features carry their position, and
  DINOSAUR adds none: without it a slot cannot know where its object is), plus Gaussian noise
  (``--noise`` per dimension, drawn once per frame);
- ``encoder``: the frozen CNN encoder of a slot model trained on the easy scene
  (``--checkpoint``, default the committed ``benchmarks/results/slots/slots.pt``), its feature
  map average-pooled to the patch grid.

The segmentation is read to build the ``onehot`` features (that is the point: they are known
to separate the objects) and by the evaluation. Reported: FG-ARI / mBO of the decoder masks
upsampled to the image (the evaluation of ``examples/pretrain_slots.py``), the same at patch
resolution (the decoder masks on the patch grid against each patch's majority id:
:func:`patch_metrics`), the mean largest mask (1 / K: masks that do not decide), the mean largest
attention and the spread of the slots (:func:`mask_stats`; near 0: the slots are all alike), and
the ceiling of patch-resolution masks (the true patch shares upsampled as the decoder masks are).
Target: FG-ARI >= 0.9, at the image's pixels where the ceiling allows it, else at the patches
(``target_level``; the attention decoder is scored at the pixels): with 4x4 patches of 64x64
frames the ceiling is about 0.875.

Usage::

    python benchmarks/object_discovery_dinosaur_check.py --frames $RUNS/dinosaur/pixel_textured
    python benchmarks/object_discovery_dinosaur_check.py --features encoder --frames RUN_DIR

(``--frames``: a folder with ``train.pt`` / ``eval.pt``; the recorded command names it with
:func:`~torchrl_oc.utils.run_dir.portable_path`, so set ``RUNS`` to the run root.)

Writes ``benchmarks/results/object_discovery_dinosaur_check[_encoder].json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

import torch
from torch import nn

from torchrl_oc.metrics import fg_ari, mbo, video_fg_ari
from torchrl_oc.modules import SlotAttention, load_slot_model
from torchrl_oc.slot_training import (
    SlotTrainConfig,
    background_image,
    build_slot_model,
    evaluate_slot_model,
    lr_factor,
    prepare_training_data,
    sample_batch,
    train_loss,
)
from torchrl_oc.utils.host import host_info
from torchrl_oc.utils.run_dir import portable_path
from torchrl_oc.utils.slot_data import collect_slot_frames, frames_to_float, load_slot_frames

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
NUM_IDS = 6  # background, pucks 1-4, robot (id n + 1 <= 5)


def patch_shares(seg: torch.Tensor, patch_size: int) -> torch.Tensor:
    """``[..., N, NUM_IDS]``: each patch's share of every id of ``seg`` ``[..., H, W]``."""
    lead = seg.shape[:-2]
    onehot = nn.functional.one_hot(seg.reshape(-1, *seg.shape[-2:]).long(), NUM_IDS)
    shares = nn.functional.avg_pool2d(onehot.permute(0, 3, 1, 2).float(), patch_size)
    return shares.flatten(2).transpose(1, 2).reshape(*lead, -1, NUM_IDS)


def position_code(grid: int, bands: int = 4) -> torch.Tensor:
    """``[grid * grid, 4 * bands]``: sin / cos of each patch's row and column at ``bands``
    octaves (what a ViT's position embedding gives its features), unit rows."""
    pos = (torch.arange(grid) + 0.5) / grid
    freq = math.pi * 2.0 ** torch.arange(bands)
    one = torch.cat([torch.sin(pos[:, None] * freq), torch.cos(pos[:, None] * freq)], -1)
    code = torch.cat([one[:, None].expand(-1, grid, -1), one[None].expand(grid, -1, -1)], -1)
    code = code.reshape(grid * grid, -1)
    return code / code.norm(dim=-1, keepdim=True)


def onehot_features(
    seg, patch_size: int, dim: int, noise: float, seed: int, position: float = 0.5
) -> torch.Tensor:
    """Patch shares of the ids through a fixed random ``[NUM_IDS, dim]`` matrix with unit rows,
    plus ``position`` times :func:`position_code` through another one, plus Gaussian noise.

    Without the position term the features say *what* each patch is but not *where*: a slot
    that gathers one puck's patches then does not know where its puck is, and the decoder
    cannot place its mask (DINOSAUR adds no position encoding: it relies on the ViT's).
    """
    gen = torch.Generator().manual_seed(seed)
    proj = torch.randn(NUM_IDS, dim, generator=gen)
    proj = proj / proj.norm(dim=1, keepdim=True)
    feats = patch_shares(seg, patch_size) @ proj
    if position:
        code = position_code(seg.shape[-1] // patch_size)
        proj_pos = torch.randn(code.shape[-1], dim, generator=gen) / code.shape[-1] ** 0.5
        feats = feats + position * code @ proj_pos
    return feats + noise * torch.randn(feats.shape, generator=gen)


@torch.no_grad()
def encoder_features(path: Path, pixels: torch.Tensor, patch_size: int) -> torch.Tensor:
    """The frozen CNN encoder of a pixel slot model, average-pooled to the patch grid."""
    model, _ = load_slot_model(path)
    model.eval()
    lead, out = pixels.shape[:-3], []
    flat = pixels.reshape(-1, *pixels.shape[-3:])
    for chunk in flat.split(64):
        images = frames_to_float(chunk)
        tokens = model.encoder(images)  # [B, h * w, D]
        h, w = model.encoder.output_size(*images.shape[-2:])
        grid = tokens.transpose(1, 2).reshape(tokens.shape[0], -1, h, w)
        scale = patch_size * h // images.shape[-2]
        out.append(nn.functional.avg_pool2d(grid, scale).flatten(2).transpose(1, 2))
    feats = torch.cat(out)
    return feats.reshape(*lead, *feats.shape[1:])


def ceiling(seg: torch.Tensor, patch_size: int) -> dict:
    """FG-ARI / mBO of the true patch shares, upsampled bilinearly like the decoder masks."""
    shares = patch_shares(seg, patch_size)  # [E, T, N, ids]
    g = seg.shape[-1] // patch_size
    masks = shares.transpose(-1, -2).reshape(-1, NUM_IDS, g, g)
    masks = nn.functional.interpolate(masks, size=seg.shape[-2:], mode="bilinear")
    masks = masks.reshape(*seg.shape[:2], NUM_IDS, *seg.shape[-2:])
    return {"fg_ari": float(fg_ari(masks, seg).nanmean()), "mbo": float(mbo(masks, seg).nanmean())}


@torch.no_grad()
def patch_metrics(model, frames, features, patch_size: int, seed: int) -> dict:
    """FG-ARI / mBO of the decoder masks on the patch grid against each patch's majority id
    (the ceiling is 1: a patch-level mask can match that exactly), every frame from the same
    initial slots as :func:`~torchrl_oc.slot_training.slot_masks`."""
    seg = frames["segmentation"].long()
    g = seg.shape[-1] // patch_size
    true = patch_shares(seg, patch_size).argmax(-1).reshape(*seg.shape[:2], g, g)
    init = model.slot_attention.sample_slots((1,), generator=torch.Generator().manual_seed(seed))
    flat = features.flatten(0, 1)
    masks = torch.cat(
        [model(None, init.expand(c.shape[0], -1, -1), features=c).masks for c in flat.split(64)]
    )
    masks = masks.reshape(*seg.shape[:2], *masks.shape[1:])
    return {
        "fg_ari": float(fg_ari(masks, true).nanmean()),
        "mbo": float(mbo(masks, true).nanmean()),
    }


@torch.no_grad()
def mask_stats(model, features) -> dict:
    """How decided the masks are and how alike the slots: the mean largest decoder mask and
    attention (1 / K when uniform over the K slots), and the slots' spread (mean distance of a
    slot from the mean of its image's slots over the mean slot norm; near 0: all alike)."""
    out = model(None, features=features, generator=torch.Generator().manual_seed(0))
    s = out.slots
    spread = (s - s.mean(-2, keepdim=True)).norm(dim=-1).mean() / s.norm(dim=-1).mean()
    return {"mask_max_mean": float(out.masks.max(-3).values.mean()),
            "attention_max_mean": float(out.attention.max(-3).values.mean()),
            "slot_spread": float(spread)}  # fmt: skip


def attention_loss(model, batch) -> torch.Tensor:
    """``--decoder attention``: each patch rebuilt from Slot Attention's own attention ``a``
    and the slots' attention-weighted mean features (soft k-means; the feature analogue of the
    pixel model's mean-colour decoder, not the paper's), weighted per patch like the MLP's."""
    x = batch["features"]
    _, a = model.slot_attention(model.projection(x))  # [B, K, N], softmax over K
    mean = (a @ x) / a.sum(-1, keepdim=True).clamp_min(1e-6)  # [B, K, F]
    err = (a.transpose(1, 2) @ mean - batch["target"]).pow(2).mean(-1)  # [B, N]
    return (batch["weight"] * err).mean()


@torch.no_grad()
def attention_metrics(model, frames, features, seed: int) -> dict:
    """FG-ARI / mBO of Slot Attention's attention (every frame from the same initial slots, as
    :func:`~torchrl_oc.slot_training.slot_masks`), upsampled bilinearly to the image."""
    init = model.slot_attention.sample_slots((1,), generator=torch.Generator().manual_seed(seed))
    flat = features.flatten(0, 1)
    _, a = model.slot_attention(model.projection(flat), init.expand(flat.shape[0], -1, -1))
    g = model.extractor.grid_size
    size = frames["segmentation"].shape[-2:]
    masks = nn.functional.interpolate(a.reshape(-1, a.shape[1], *g), size=size, mode="bilinear")
    masks = masks.reshape(*features.shape[:2], *masks.shape[1:])
    seg = frames["segmentation"].long()
    return {"fg_ari": float(fg_ari(masks, seg).nanmean()), "mbo": float(mbo(masks, seg).nanmean()),
            "video_fg_ari": float(video_fg_ari(masks, seg).nanmean()),
            "mask_max_mean": float(masks.max(2).values.mean())}  # fmt: skip


def get_frames(args):
    if args.frames is not None:
        train, info = load_slot_frames(args.frames / "train.pt")
        return train, load_slot_frames(args.frames / "eval.pt")[0], info.get("env_kwargs")
    kw = {"camera_zoom": 1.25, "scene": args.scene}
    if args.features == "encoder":  # the scenes the slot model was trained on
        meta = load_slot_model(args.checkpoint)[1]
        kw = {"camera_zoom": meta.get("camera_zoom", 1.0), "scene": meta.get("scene", "plain")}
        if meta.get("robot_rgba") is not None:
            kw["robot_rgba"] = tuple(meta["robot_rgba"])
    common = dict(steps=20, env_kwargs=kw)
    return (
        collect_slot_frames((2, 3, 4), episodes=10, seed=0, **common),
        collect_slot_frames((2, 3, 4), episodes=2, seed=2, **common),
        kw,
    )


def command(argv: list[str]) -> str:
    """The command line as a results file records it: the paths after ``--frames``,
    ``--checkpoint`` and ``--out`` through :func:`~torchrl_oc.utils.run_dir.portable_path`."""
    words, path_next = [], False
    for word in argv:
        words.append(portable_path(word, root=ROOT) if path_next else word)
        path_next = word in ("--frames", "--checkpoint", "--out")
    return " ".join(["python", f"benchmarks/{Path(__file__).name}", *words])


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--features", choices=("onehot", "encoder"), default="onehot")
    p.add_argument("--frames", type=Path, default=None, help="folder with train.pt / eval.pt")
    p.add_argument("--scene", choices=("plain", "textured"), default="textured",
                   help="onehot: the scene of the frames collected without --frames (encoder: "
                   "the checkpoint's own scene)")  # fmt: skip
    p.add_argument("--checkpoint", type=Path, default=RESULTS / "slots" / "slots.pt")
    p.add_argument("--noise", type=float, default=0.05)
    p.add_argument("--position", type=float, default=0.5, help="weight of the position code")
    p.add_argument("--decoder-type", choices=("mlp", "attention"), default="mlp",
                   help="mlp: DINOSAUR's MLP patch decoder; attention: attention_loss")  # fmt: skip
    p.add_argument("--decoder-hidden", type=int, default=128)
    p.add_argument("--decoder-layers", type=int, default=3)
    p.add_argument("--patch-size", type=int, default=4, help="4: the committed DINOSAUR's")
    p.add_argument("--dim", type=int, default=64, help="onehot feature size")
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--lr", type=float, default=4e-4)
    p.add_argument("--num-slots", type=int, default=10)
    p.add_argument("--slot-dim", type=int, default=64,
                   help="slot size: a slot small enough not to hold the whole scene")  # fmt: skip
    p.add_argument(
        "--slot-attention",
        choices=SlotAttention.STYLES,
        default="locatello",
        help="Slot Attention's module settings (videosaur: the authors' release)",
    )
    p.add_argument("--fg-fraction", type=float, default=0.5)
    p.add_argument("--eval-every", type=int, default=250)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    suffix = (
        ("" if args.features == "onehot" else "_encoder")
        + ("" if args.patch_size == 4 else f"_p{args.patch_size}")
        + ("" if args.decoder_type == "mlp" else f"_{args.decoder_type}")
    )
    out_path = args.out or RESULTS / f"object_discovery_dinosaur_check{suffix}.json"
    train, held_out, frames_env = get_frames(args)
    if args.features == "onehot":
        make = lambda f: onehot_features(  # noqa: E731
            f["segmentation"], args.patch_size, args.dim, args.noise, args.seed, args.position
        )
    else:
        make = lambda f: encoder_features(args.checkpoint, f["pixels"], args.patch_size)  # noqa: E731
    f_train, f_eval = make(train), make(held_out)
    # the committed DINOSAUR recipe (benchmarks/results/slots/dinosaur/command.txt), F = features
    cfg = SlotTrainConfig(
        model="dinosaur", slot_init="gaussian", num_slots=args.num_slots, slot_dim=args.slot_dim,
        patch_size=args.patch_size, vit_dim=f_train.shape[-1], vit_depth=1, vit_heads=1, decoder_hidden=args.decoder_hidden,
        decoder_layers=args.decoder_layers, batch_size=16, lr=args.lr, warmup_steps=200, total_steps=args.steps,
        fg_fraction=args.fg_fraction, seed=args.seed, precision="fp32",
        slot_attention=args.slot_attention,
    )  # fmt: skip
    torch.manual_seed(cfg.seed)
    size = train["pixels"].shape[-2]
    model = build_slot_model(cfg, size)  # its (random) ViT is not used: features are given
    pixels = train["pixels"].reshape(-1, *train["pixels"].shape[-3:])
    background = background_image(pixels)
    data = prepare_training_data(model, train["pixels"], background, cfg, features=f_train)
    skip = ("extractor.",) if args.decoder_type == "mlp" else ("extractor.", "decoder.")
    params = [p for n, p in model.named_parameters() if not n.startswith(skip)]
    optim = torch.optim.Adam(params, lr=cfg.lr)
    sched = torch.optim.lr_scheduler.LambdaLR(optim, lambda s: lr_factor(s, cfg))
    gen = torch.Generator().manual_seed(cfg.seed)
    rows, losses, wall = [], [], 0.0
    model.train()
    for step in range(1, cfg.total_steps + 1):
        t0 = time.perf_counter()
        batch = sample_batch(data, cfg, gen)
        if args.decoder_type == "mlp":
            loss = train_loss(model, batch, background, cfg, gen)
        else:
            loss = attention_loss(model, batch)
        optim.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(params, cfg.grad_clip)
        optim.step()
        sched.step()
        wall += time.perf_counter() - t0
        losses.append(float(loss.detach()))
        if step % args.eval_every == 0 or step == cfg.total_steps:
            model.eval()
            if args.decoder_type == "mlp":
                metrics = evaluate_slot_model(model, held_out, seed=cfg.seed, features=f_eval)
                patch = patch_metrics(model, held_out, f_eval, cfg.patch_size, cfg.seed)
                metrics.update({f"patch_{k}": v for k, v in patch.items()})
                metrics.update(mask_stats(model, f_eval.flatten(0, 1)[:64]))
            else:
                metrics = attention_metrics(model, held_out, f_eval, cfg.seed)
            model.train()
            rows.append({"step": step, "loss": sum(losses) / len(losses), **metrics,
                         "images_per_s": step * cfg.batch_size / wall})  # fmt: skip
            losses = []
            print(json.dumps(rows[-1]), flush=True)
    final = rows[-1]
    ceil = ceiling(held_out["segmentation"], cfg.patch_size)
    level = "pixels" if ceil["fg_ari"] >= 0.9 or args.decoder_type != "mlp" else "patches"
    score = final["fg_ari"] if level == "pixels" else final["patch_fg_ari"]
    out = {
        "command": command(argv if argv is not None else sys.argv[1:]),
        "host": host_info(),
        "features": args.features,
        "decoder": args.decoder_type,
        "feature_dim": int(f_train.shape[-1]),
        "noise": args.noise if args.features == "onehot" else None,
        "position": args.position if args.features == "onehot" else None,
        "checkpoint": args.checkpoint.name if args.features == "encoder" else None,
        "frames": {
            "train": int(train.numel()),
            "held_out": int(held_out.numel()),
            "env": frames_env,
        },  # fmt: skip
        "config": dataclasses.asdict(cfg),
        "steps": cfg.total_steps,
        "train_images_per_s": final["images_per_s"],
        "target_fg_ari": 0.9,
        "target_level": level,
        "results": {
            "dinosaur": {
                k: v for k, v in final.items() if k not in ("step", "loss", "images_per_s")
            },
            "patch_ceiling": ceil,
        },
        "passed": score >= 0.9,
        "learning_curve": rows,
    }
    out_path.write_text(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    result = main()
    print(json.dumps(result["results"], indent=1))
