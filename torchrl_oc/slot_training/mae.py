"""MAE pre-training of the ViT of DINOSAUR and the video model (He et al. 2022,
https://arxiv.org/abs/2111.06377), resumable."""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import torch
from tqdm.auto import tqdm

from torchrl_oc.modules import MaskedAutoencoder
from torchrl_oc.slot_training.config import MAE_COLUMNS, SlotTrainConfig, lr_factor
from torchrl_oc.utils.progress import ProgressLog
from torchrl_oc.utils.run_dir import atomic_save
from torchrl_oc.utils.slot_data import frames_to_float

__all__ = ["copy_vit_checkpoint", "pretrain_mae"]


def pretrain_mae(
    pixels: torch.Tensor,
    cfg: SlotTrainConfig,
    logdir: str | Path,
    *,
    held_out: torch.Tensor | None = None,
    eval_every: int = 250,
    stop_at: int | None = None,
    run_args: dict | None = None,
    progress: bool = False,
) -> Path | None:
    """MAE pre-training of DINOSAUR's ViT on uint8 frames ``[M, H, W, 3]``; resumable.

    A :class:`~torchrl_oc.modules.MaskedAutoencoder` of ``cfg``'s ViT sizes is trained
    ``cfg.mae_steps`` steps; every ``eval_every`` steps a row (mean training loss, the loss on
    up to 256 ``held_out`` frames with a fixed mask, images/s, wall time) goes to
    ``logdir/mae_progress.csv`` and the state to ``logdir/mae_checkpoint.pt``, from which a
    later call continues exactly. At the end the ViT's weights are written to ``logdir/vit.pt``
    (what :func:`build_slot_model` takes as ``vit_checkpoint``). A ``logdir/vit.pt`` already there
    is returned as it is.

    Keyword Args:
        stop_at (int, optional): checkpoint and return ``None`` at this step.
        run_args (dict, optional): stored in the checkpoint (the options of the run).

    Returns:
        Path: ``logdir/vit.pt``, or ``None`` when stopped by ``stop_at``.
    """
    logdir = Path(logdir)
    vit_path, ckpt_path = logdir / "vit.pt", logdir / "mae_checkpoint.pt"
    if vit_path.is_file():
        return vit_path
    image_size = tuple(pixels.shape[-3:-1])
    torch.manual_seed(cfg.seed)
    mae = MaskedAutoencoder.build(
        image_size,
        patch_size=cfg.patch_size,
        embed_dim=cfg.vit_dim,
        depth=cfg.vit_depth,
        num_heads=cfg.vit_heads,
        decoder_dim=cfg.mae_decoder_dim,
        decoder_depth=cfg.mae_decoder_depth,
        decoder_heads=max(h for h in (1, 2, 4) if cfg.mae_decoder_dim % h == 0),
        mask_ratio=cfg.mae_mask_ratio,
    )
    optim = torch.optim.AdamW(mae.parameters(), lr=cfg.mae_lr, weight_decay=0.05)
    sched = torch.optim.lr_scheduler.LambdaLR(optim, lambda s: lr_factor(s, cfg, mae=True))
    gen = torch.Generator().manual_seed(cfg.seed + 1)
    step, rows, wall = 0, [], 0.0
    if ckpt_path.is_file():
        ckpt = torch.load(ckpt_path, weights_only=False)
        mae.load_state_dict(ckpt["mae"])
        optim.load_state_dict(ckpt["optim"])
        sched.load_state_dict(ckpt["sched"])
        gen.set_state(ckpt["generator"])
        step, rows, wall = ckpt["step"], ckpt["rows"], ckpt["wall_time_s"]
    log = ProgressLog(logdir / "mae_progress.csv", MAE_COLUMNS, rows=rows)
    probe = None
    if held_out is not None:
        flat = held_out.reshape(-1, *held_out.shape[-3:])
        probe = flat[torch.linspace(0, flat.shape[0] - 1, min(256, flat.shape[0])).long()]

    def held_out_loss() -> float:
        if probe is None:
            return float("nan")
        mae.eval()
        g = torch.Generator().manual_seed(0)
        with torch.no_grad():
            total = sum(
                float(mae(frames_to_float(c), generator=g).loss) * c.shape[0]
                for c in probe.split(64)
            )
        mae.train()
        return total / probe.shape[0]

    stop = cfg.mae_steps if stop_at is None else min(stop_at, cfg.mae_steps)
    losses, t_block, n_block = [], time.perf_counter(), 0
    mae.train()
    bar = tqdm(total=cfg.mae_steps, initial=step, disable=not progress, desc="mae")
    while step < stop:
        t0 = time.perf_counter()
        idx = torch.randint(0, pixels.shape[0], (cfg.mae_batch_size,), generator=gen)
        loss = mae(frames_to_float(pixels[idx]), generator=gen).loss
        optim.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.grad_clip:
            torch.nn.utils.clip_grad_norm_(mae.parameters(), cfg.grad_clip)
        optim.step()
        sched.step()
        step += 1
        wall += time.perf_counter() - t0
        losses.append(float(loss.detach()))
        n_block += cfg.mae_batch_size
        bar.update(1)
        if step % eval_every == 0 or step in (cfg.mae_steps, stop):
            rate = n_block / (time.perf_counter() - t_block)
            row = {"step": step, "loss": sum(losses) / len(losses)}
            row.update(held_out_loss=held_out_loss(), images_per_s=rate, wall_time_s=wall)
            log.append(row)
            bar.write(
                f"mae step {step}: loss {row['loss']:.4f}, held out {row['held_out_loss']:.4f}"
            )
            atomic_save(
                {
                    "mae": mae.state_dict(),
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
            losses, t_block, n_block = [], time.perf_counter(), 0
    bar.close()
    if step < cfg.mae_steps:
        return None
    return atomic_save(mae.vit.state_dict(), vit_path)


def copy_vit_checkpoint(src: str | Path, logdir: str | Path) -> Path:
    """Copy a given ViT weight file to ``logdir/vit.pt`` (the run then holds what it used)."""
    dst = Path(logdir) / "vit.pt"
    if not dst.is_file():
        tmp = dst.with_name(dst.name + ".tmp")
        shutil.copyfile(Path(src).expanduser(), tmp)
        tmp.replace(dst)
    return dst
