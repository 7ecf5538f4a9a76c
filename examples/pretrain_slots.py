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

The default model is the committed recipe (``--preset slots`` adds
``--robot-rgba 0.08 0.08 0.08 1``: the robot drawn in one colour):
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
bf16). The config (:class:`~torchrl_oc.slot_training.SlotPretrainConfig`, one field a flag:
``--help`` prints each one's meaning, default and choices), the trainer
(:class:`~torchrl_oc.slot_training.SlotTrainer`), the frames and the model code are in
:mod:`torchrl_oc.slot_training`; this script is the loop. Every committed run is a preset
(``examples/presets/pretrain_slots/NAME.json``, named as its folder in
``benchmarks/results/slots/``; ``slots`` is the committed pixel model).

Usage::

    python examples/pretrain_slots.py --preset slots --logdir runs/slots/pixel
    python examples/pretrain_slots.py --preset slots --logdir runs/slots/pixel --resume
    python examples/pretrain_slots.py --preset dinosaur --logdir runs/slots/dinosaur
    python examples/pretrain_slots.py --logdir runs/slots/video --model video \
        --slot-init gaussian --robot-rgba 0.08 0.08 0.08 1 \
        --vit-checkpoint runs/slots/dinosaur/vit.pt
    python examples/pretrain_slots.py --logdir runs/slots/textured --scene textured
    python examples/pretrain_slots.py --help      # every flag: its meaning, default, choices
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

import torch
from tqdm.auto import tqdm

from torchrl_oc.modules import save_slot_model
from torchrl_oc.slot_training import (
    PROGRESS_COLUMNS,
    SlotTrainer,
    copy_vit_checkpoint,
    evaluate_slot_model,
    load_or_collect_frames,
    parse_pretrain_config,
    pretrain_mae,
    resume_checkpoint,
    save_slot_figure,
)
from torchrl_oc.utils import ProgressLog
from torchrl_oc.utils.cli import load_presets
from torchrl_oc.utils.run_dir import atomic_save

#: the presets (``--preset NAME``): one JSON file per committed run, named as its results folder
PRESETS = Path(__file__).resolve().parent / "presets" / "pretrain_slots"


def main(argv: list[str] | None = None) -> dict:
    cfg = parse_pretrain_config(
        argv, presets=load_presets(PRESETS), description=__doc__.splitlines()[0]
    )  # bad options exit here, before anything is written
    torch.set_num_threads(1)
    ckpt = resume_checkpoint(cfg)  # refuses a new run over an old one, or changed options
    run_args, logdir = cfg.run_args(), cfg.logdir
    logdir.mkdir(parents=True, exist_ok=True)
    (logdir / "config.json").write_text(json.dumps(run_args, indent=2))

    train, held_out = load_or_collect_frames(cfg)
    model_cfg = cfg.train_config()
    vit_path = None
    if cfg.model != "pixel" and cfg.vit_checkpoint:
        vit_path = copy_vit_checkpoint(cfg.vit_checkpoint, logdir)
    elif cfg.model != "pixel":  # stage 1: MAE pre-training of the ViT on the same frames
        vit_path = pretrain_mae(
            train["pixels"].reshape(-1, *train["pixels"].shape[-3:]),
            model_cfg,
            logdir,
            held_out=held_out["pixels"],
            eval_every=cfg.eval_every,
            run_args=run_args,
            progress=cfg.progress,
        )
    # the model, its data (a frozen ViT's features computed once), Adam, schedule, generator
    trainer = SlotTrainer(model_cfg, train["pixels"], vit_checkpoint=vit_path)
    rows, wall = [], 0.0
    if ckpt is not None:
        trainer.load_state_dict(ckpt)
        rows, wall = ckpt["rows"], ckpt["wall_time_s"]
    log = ProgressLog(logdir / "progress.csv", PROGRESS_COLUMNS, rows=rows)
    bar = tqdm(total=cfg.steps, initial=trainer.step, disable=not cfg.progress, desc="slots")
    losses, t_block, n_block = [], time.perf_counter(), 0
    stop = cfg.steps if cfg.stop_at is None else min(cfg.stop_at, cfg.steps)
    while trainer.step < stop:
        t0 = time.perf_counter()
        loss, images = trainer.train_step()
        wall += time.perf_counter() - t0
        losses.append(loss)
        n_block += images
        bar.update(1)
        bar.set_postfix(loss=f"{loss:.4f}")
        step = trainer.step
        if step % cfg.eval_every == 0 or step in (cfg.steps, stop):
            rate = n_block / (time.perf_counter() - t_block)
            metrics = evaluate_slot_model(trainer.model, held_out, seed=cfg.seed)
            row = {"step": step, "loss": sum(losses) / len(losses), **metrics}
            log.append({**row, "images_per_s": rate, "wall_time_s": wall})
            bar.write(f"step {step}: " + ", ".join(f"{k} {v:.4f}" for k, v in metrics.items()))
            state = {**trainer.state_dict(), "rows": log.rows, "wall_time_s": wall}
            atomic_save({**state, "args": run_args}, logdir / "checkpoint.pt")
            losses, t_block, n_block = [], time.perf_counter(), 0
    bar.close()
    if trainer.step < cfg.steps:  # --stop-at: resumable, no final files yet
        return log.rows[-1] if log.rows else {}

    model = trainer.model
    final = log.rows[-1] if log.rows else evaluate_slot_model(model, held_out, seed=cfg.seed)
    mae_log = logdir / "mae_progress.csv"
    save_slot_model(
        logdir / "slots.pt",
        model,
        config=dataclasses.asdict(model_cfg),
        args=run_args,
        eval={k: final[k] for k in ("fg_ari", "mbo", "video_fg_ari", "mse", "puck_mse")},
        steps=trainer.step,
        mae=ProgressLog.read(mae_log)[-1] if (logdir / "mae_checkpoint.pt").exists() else None,
        camera_zoom=cfg.camera_zoom,
        robot_rgba=run_args["robot_rgba"],
        scene=cfg.scene,
        scene_seed=cfg.scene_seed,
    )
    save_slot_figure(logdir / "slots.png", model, held_out, seed=cfg.seed)
    return final


if __name__ == "__main__":
    try:
        main()
    except (ValueError, NotImplementedError, FileNotFoundError, FileExistsError) as err:
        sys.exit(f"error: {err}")
