"""Pre-train a slot encoder on random-policy frames of MultiObjectRearrange (SMORL's first stage).

Slot Attention autoencoder (Locatello et al. 2020, https://arxiv.org/abs/2006.15055) trained by
pixel reconstruction, the object encoder of visual SMORL (Zadaianchuk et al. 2021,
https://arxiv.org/abs/2011.14381). The loop: collect random-policy episodes with 2-4 pucks
(pixels for training; the ground-truth segmentation of held-out episodes for evaluation only),
then train; every ``--eval-every`` steps evaluate FG-ARI, mBO and the reconstruction error on
puck pixels, append a row to ``progress.csv`` and checkpoint (``--resume`` continues exactly).
At the end it writes ``slots.pt`` (:func:`torchrl_oc.modules.save_slot_model`, config and
evaluation numbers in its metadata; what ``SlotEncoderTransform.from_checkpoint`` reads) and
``slots.png`` (frames, reconstructions, per-slot masks).

The default model is the committed recipe (``benchmarks/results/slots/command.txt``, which
also passes ``--robot-rgba 0.08 0.08 0.08 1``: the robot drawn in one colour):
``--decoder mean_colour``, a :class:`~torchrl_oc.modules.SlotSegmenter` (Slot Attention masks
painted with each slot's mean colour, no learned decoder; 10 minutes to train on one CPU thread)
with 10 learned initial slots (``--slot-init learned``, BO-QSA).
``--decoder pixel_mlp`` / ``broadcast8`` train the :class:`~torchrl_oc.modules.SlotAutoencoder`
with a learned decoder instead (``pixel_mlp`` on ``--sample-pixels`` sampled pixels per image).

``--model dinosaur`` trains DINOSAUR (Seitzer et al. 2023, https://arxiv.org/abs/2209.14860)
instead, in two stages: a small timm ViT (``--patch-size 4``: a 16x16 grid) is pre-trained
MAE-style (He et al. 2022, https://arxiv.org/abs/2111.06377) on the training frames for
``--mae-steps`` (``mae_progress.csv``, resumable from ``mae_checkpoint.pt``) and saved as
``vit.pt`` (or ``--vit-checkpoint PATH`` is copied there); then the
:class:`~torchrl_oc.modules.Dinosaur` on that frozen ViT (its features computed once) learns to
reconstruct its features, with the same evaluation (its patch masks upsampled to the image),
``progress.csv``, ``--resume`` and final files as the pixel model. It needs
``--slot-init gaussian``; ``--centre-features`` makes the decoder reconstruct each patch's
features minus their mean at that patch over the training frames (a variant, not the paper's).
``--model video`` trains the recurrent :class:`~torchrl_oc.modules.VideoSlotModel` (VideoSAUR,
https://arxiv.org/abs/2306.04829) the same way on clips of ``--clip-length`` consecutive
frames (temporal similarity loss plus ``--feature-weight`` times feature reconstruction);
``--vit-checkpoint`` can reuse the ViT of a DINOSAUR run.

``--scene textured`` collects the hard scene (``MultiObjectRearrange(scene="textured")``:
textures, clutter, random light); ``--precision auto|bf16|fp32`` picks the autocast
(:func:`torchrl_oc.utils.precision.resolve_precision`; ``auto`` is fp32 on hosts without native
bf16). The model code is :mod:`torchrl_oc.slot_training`.

Usage::

    python examples/pretrain_slots.py --logdir runs/slots/pixel --robot-rgba 0.08 0.08 0.08 1
    python examples/pretrain_slots.py --logdir runs/slots/pixel --robot-rgba 0.08 0.08 0.08 1 \
        --resume
    python examples/pretrain_slots.py --logdir runs/slots/dinosaur --model dinosaur \
        --slot-init gaussian --robot-rgba 0.08 0.08 0.08 1
    python examples/pretrain_slots.py --logdir runs/slots/video --model video \
        --slot-init gaussian --robot-rgba 0.08 0.08 0.08 1 \
        --vit-checkpoint runs/slots/dinosaur/vit.pt
    python examples/pretrain_slots.py --logdir runs/slots/textured --scene textured
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import torch
from tqdm.auto import tqdm

from torchrl_oc.modules import save_slot_model
from torchrl_oc.slot_training import (
    SlotTrainConfig,
    background_image,
    build_slot_model,
    copy_vit_checkpoint,
    evaluate_slot_model,
    lr_factor,
    prepare_training_data,
    pretrain_mae,
    sample_batch,
    save_slot_figure,
    train_loss,
)
from torchrl_oc.utils import ProgressLog
from torchrl_oc.utils.precision import PRECISIONS, resolve_precision
from torchrl_oc.utils.run_dir import atomic_save
from torchrl_oc.utils.slot_data import (
    collect_slot_frames,
    load_slot_frames,
    save_slot_frames,
)

COLUMNS = (
    "step",
    "loss",
    "fg_ari",
    "mbo",
    "video_fg_ari",
    "mse",
    "puck_mse",
    "images_per_s",
    "wall_time_s",
)
#: options that may differ between a run and its resumption
RESUMABLE = {"resume", "eval_every", "progress", "stop_at"}


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--logdir", type=Path, required=True)
    p.add_argument("--model", choices=("pixel", "dinosaur", "video"), default="pixel")
    p.add_argument("--steps", type=int, default=3000, help="training steps")
    p.add_argument("--eval-every", type=int, default=250)
    p.add_argument("--resume", action="store_true", help="continue from logdir/checkpoint.pt")
    p.add_argument(
        "--stop-at",
        type=int,
        default=None,
        help="checkpoint and stop at this step (continue later with --resume)",
    )
    p.add_argument("--no-progress", dest="progress", action="store_false")
    # data
    p.add_argument("--n-objects", type=int, nargs="+", default=[2, 3, 4])
    p.add_argument("--train-episodes", type=int, default=40, help="per puck count")
    p.add_argument("--eval-episodes", type=int, default=4, help="per puck count (held out)")
    p.add_argument("--episode-steps", type=int, default=40)
    p.add_argument("--image-size", type=int, default=64)
    p.add_argument("--camera-zoom", type=float, default=1.25)
    p.add_argument(
        "--robot-rgba",
        type=float,
        nargs=4,
        default=None,
        metavar=("R", "G", "B", "A"),
        help="draw the robot in this one colour (MultiObjectRearrange(robot_rgba=...))",
    )
    p.add_argument(
        "--scene",
        choices=("plain", "textured"),
        default="plain",
        help="MultiObjectRearrange(scene=...): textured is the hard scene (textures, clutter, light)",
    )
    p.add_argument("--scene-seed", type=int, default=0, help="the textured scene's texture set")
    p.add_argument(
        "--frames",
        type=Path,
        default=None,
        help="folder with train.pt / eval.pt of save_slot_frames (skips collection)",
    )
    # model and optimisation: the fields of SlotTrainConfig
    defaults = SlotTrainConfig()
    for f in dataclasses.fields(SlotTrainConfig):
        if f.name in ("model", "total_steps"):
            continue
        value = getattr(defaults, f.name)
        flag = "--" + f.name.replace("_", "-")
        if isinstance(value, bool):
            p.add_argument(flag, action=argparse.BooleanOptionalAction, default=value)
        elif isinstance(value, tuple):
            p.add_argument(flag, type=int, nargs="+", default=list(value))
        elif f.name == "precision":
            p.add_argument(
                flag, choices=PRECISIONS, default=value, help="autocast: auto / bf16 / fp32"
            )
        else:
            p.add_argument(flag, type=type(value), default=value)
    return p.parse_args(argv)


def make_config(args: argparse.Namespace) -> SlotTrainConfig:
    kw = {
        f.name: getattr(args, f.name)
        for f in dataclasses.fields(SlotTrainConfig)
        if f.name not in ("model", "total_steps")
    }
    kw["encoder_strides"] = tuple(kw["encoder_strides"])
    cfg = SlotTrainConfig(model=args.model, total_steps=args.steps, **kw)
    cfg.check()
    return cfg


def get_frames(args: argparse.Namespace):
    """Held-out and training frames: from --frames, from logdir (resume) or collected now."""
    source = args.frames if args.frames is not None else args.logdir
    if (source / "train.pt").is_file() and (source / "eval.pt").is_file():
        return load_slot_frames(source / "train.pt")[0], load_slot_frames(source / "eval.pt")[0]
    if args.frames is not None:
        raise FileNotFoundError(f"--frames {args.frames} lacks train.pt and eval.pt.")
    env_kwargs = {"image_size": args.image_size, "camera_zoom": args.camera_zoom}
    if args.robot_rgba is not None:
        env_kwargs["robot_rgba"] = tuple(args.robot_rgba)
    if args.scene != "plain":
        env_kwargs.update(scene=args.scene, scene_seed=args.scene_seed)
    common = dict(steps=args.episode_steps, env_kwargs=env_kwargs)
    ev = collect_slot_frames(args.n_objects, episodes=args.eval_episodes, seed=1, **common)
    tr = collect_slot_frames(args.n_objects, episodes=args.train_episodes, seed=0, **common)
    save_slot_frames(args.logdir / "eval.pt", ev, seed=1, **common)
    save_slot_frames(args.logdir / "train.pt", tr, seed=0, **common)
    return tr, ev


def main(argv=None) -> dict:
    args = parse_args(argv)
    torch.set_num_threads(1)
    cfg = make_config(args)  # bad options fail here, before anything is written
    ckpt_path = args.logdir / "checkpoint.pt"
    mae_path = args.logdir / "mae_checkpoint.pt"  # the ViT models' first stage (MAE)
    run_args = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}
    ckpt = None
    if args.resume:
        stored = next((f for f in (ckpt_path, mae_path) if f.is_file()), None)
        if stored is None:
            raise FileNotFoundError(f"--resume: no checkpoint at {ckpt_path}.")
        ckpt = torch.load(stored, weights_only=False)
        changed = {
            k
            for k, v in ckpt["args"].items()
            if k not in RESUMABLE and run_args.get(k, KeyError) != v
        }
        if changed:
            raise ValueError(
                f"--resume with options that differ from the run's: {sorted(changed)}; only "
                f"{sorted(RESUMABLE)} may change (start a new --logdir instead)."
            )
        if stored != ckpt_path:
            ckpt = None  # stopped during MAE pre-training: pretrain_mae resumes it
    elif ckpt_path.exists() or mae_path.exists():
        raise FileExistsError(
            f"{args.logdir} already holds a run; pass --resume or a new --logdir."
        )
    args.logdir.mkdir(parents=True, exist_ok=True)
    (args.logdir / "config.json").write_text(json.dumps(run_args, indent=2))

    train, held_out = get_frames(args)
    pixels = train["pixels"].reshape(-1, *train["pixels"].shape[-3:])
    background = background_image(pixels)
    vit_path = None
    if cfg.model != "pixel" and cfg.vit_checkpoint:
        vit_path = copy_vit_checkpoint(cfg.vit_checkpoint, args.logdir)
    elif cfg.model != "pixel":  # stage 1: MAE pre-training of the ViT on the same frames
        vit_path = pretrain_mae(
            pixels,
            cfg,
            args.logdir,
            held_out=held_out["pixels"],
            eval_every=args.eval_every,
            run_args=run_args,
            progress=args.progress,
        )
    torch.manual_seed(cfg.seed)
    model = build_slot_model(cfg, args.image_size, vit_checkpoint=vit_path)
    data = prepare_training_data(model, train["pixels"], background, cfg)  # frozen ViT: once
    optim = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=cfg.lr)
    sched = torch.optim.lr_scheduler.LambdaLR(optim, lambda s: lr_factor(s, cfg))
    gen = torch.Generator().manual_seed(cfg.seed)
    step, rows, wall = 0, [], 0.0
    if ckpt is not None:
        model.load_state_dict(ckpt["model"])
        optim.load_state_dict(ckpt["optim"])
        sched.load_state_dict(ckpt["sched"])
        gen.set_state(ckpt["generator"])
        step, rows, wall = ckpt["step"], ckpt["rows"], ckpt["wall_time_s"]
    log = ProgressLog(args.logdir / "progress.csv", COLUMNS, rows=rows)

    def checkpoint():
        atomic_save(
            {
                "model": model.state_dict(),
                "optim": optim.state_dict(),
                "sched": sched.state_dict(),
                "generator": gen.get_state(),
                "step": step,
                "rows": log.rows,
                "wall_time_s": wall,
                "args": run_args,
            },
            ckpt_path,
        )

    dtype = resolve_precision(cfg.precision)  # None: fp32
    bar = tqdm(total=cfg.total_steps, initial=step, disable=not args.progress, desc="slots")
    losses, t_block, n_block = [], time.perf_counter(), 0
    model.train()
    stop = cfg.total_steps if args.stop_at is None else min(args.stop_at, cfg.total_steps)
    while step < stop:
        t0 = time.perf_counter()
        batch = sample_batch(data, cfg, gen)  # frames (the video model: clips)
        with torch.autocast("cpu", dtype=dtype or torch.bfloat16, enabled=dtype is not None):
            loss = train_loss(model, batch, background, cfg, gen)
        optim.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.grad_clip:
            torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
        optim.step()
        sched.step()
        step += 1
        wall += time.perf_counter() - t0
        losses.append(float(loss.detach()))
        n_block += batch.numel()
        bar.update(1)
        bar.set_postfix(loss=f"{losses[-1]:.4f}")
        if step % args.eval_every == 0 or step in (cfg.total_steps, stop):
            rate = n_block / (time.perf_counter() - t_block)
            metrics = evaluate_slot_model(model, held_out, seed=cfg.seed)
            log.append(
                {
                    "step": step,
                    "loss": sum(losses) / len(losses),
                    **metrics,
                    "images_per_s": rate,
                    "wall_time_s": wall,
                }
            )
            bar.write(f"step {step}: " + ", ".join(f"{k} {v:.4f}" for k, v in metrics.items()))
            checkpoint()
            losses, t_block, n_block = [], time.perf_counter(), 0
    bar.close()
    if step < cfg.total_steps:  # --stop-at: resumable, no final files yet
        return log.rows[-1] if log.rows else {}

    final = log.rows[-1] if log.rows else evaluate_slot_model(model, held_out, seed=cfg.seed)
    save_slot_model(
        args.logdir / "slots.pt",
        model,
        config=dataclasses.asdict(cfg),
        args=run_args,
        eval={k: final[k] for k in ("fg_ari", "mbo", "video_fg_ari", "mse", "puck_mse")},
        steps=step,
        mae=ProgressLog.read(args.logdir / "mae_progress.csv")[-1] if mae_path.exists() else None,
        camera_zoom=args.camera_zoom,
        robot_rgba=args.robot_rgba,
        scene=args.scene,
        scene_seed=args.scene_seed,
    )
    save_slot_figure(args.logdir / "slots.png", model, held_out, seed=cfg.seed)
    return final


if __name__ == "__main__":
    try:
        main()
    except (ValueError, NotImplementedError, FileNotFoundError, FileExistsError) as err:
        sys.exit(f"error: {err}")
