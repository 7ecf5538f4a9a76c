"""The pieces of a slot pre-training run (``examples/pretrain_slots.py``): its frames, the
resumable :class:`SlotTrainer` and the checks of a run folder before anything is written."""

from __future__ import annotations

import torch
from tensordict import TensorDict

from torchrl_oc.slot_training.config import (
    RESUMABLE,
    SlotPretrainConfig,
    SlotTrainConfig,
    lr_factor,
)
from torchrl_oc.slot_training.data import background_image, prepare_training_data, sample_batch
from torchrl_oc.slot_training.losses import train_loss
from torchrl_oc.slot_training.models import build_slot_model
from torchrl_oc.utils.precision import resolve_precision
from torchrl_oc.utils.slot_data import collect_slot_frames, load_slot_frames, save_slot_frames

__all__ = ["PROGRESS_COLUMNS", "SlotTrainer", "load_or_collect_frames", "resume_checkpoint"]

#: the columns of ``progress.csv``, one row per evaluation on the held-out frames
PROGRESS_COLUMNS = (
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


def load_or_collect_frames(cfg: SlotPretrainConfig) -> tuple[TensorDict, TensorDict]:
    """The training and held-out frames ``[E, T]`` of a run.

    Read from ``cfg.frames`` (or from ``cfg.logdir``, where a resumed run saved them); else
    collected now with :func:`~torchrl_oc.utils.slot_data.collect_slot_frames` (training
    episodes seed 0, held-out ones seed 1, ``cfg.env_kwargs()``) and saved to
    ``logdir/train.pt`` and ``logdir/eval.pt``.

    Raises:
        FileNotFoundError: ``cfg.frames`` lacks ``train.pt`` or ``eval.pt``.
        ValueError: the frames are not ``image_size`` pixels wide.
    """
    source = cfg.frames if cfg.frames is not None else cfg.logdir
    if (source / "train.pt").is_file() and (source / "eval.pt").is_file():
        train, held_out = (
            load_slot_frames(source / "train.pt")[0],
            load_slot_frames(source / "eval.pt")[0],
        )
    elif cfg.frames is not None:
        raise FileNotFoundError(f"frames {cfg.frames} lacks train.pt and eval.pt.")
    else:
        common = dict(steps=cfg.episode_steps, env_kwargs=cfg.env_kwargs())
        n_objects = cfg.n_objects
        held_out = collect_slot_frames(n_objects, episodes=cfg.eval_episodes, seed=1, **common)
        train = collect_slot_frames(n_objects, episodes=cfg.train_episodes, seed=0, **common)
        save_slot_frames(cfg.logdir / "eval.pt", held_out, seed=1, **common)
        save_slot_frames(cfg.logdir / "train.pt", train, seed=0, **common)
    size = tuple(train["pixels"].shape[-3:-1])
    if size != (cfg.image_size, cfg.image_size):
        raise ValueError(
            f"the frames of {source} are {size[0]}x{size[1]} pixels, image_size is "
            f"{cfg.image_size}: pass --image-size {size[0]}."
        )
    return train, held_out


def resume_checkpoint(cfg: SlotPretrainConfig) -> dict | None:
    """The stored training state a run continues from, checked before anything is written.

    Returns:
        the contents of ``logdir/checkpoint.pt`` for ``cfg.resume``; ``None`` for a new run, or
        for one stopped during MAE pre-training (``logdir/mae_checkpoint.pt``, which
        :func:`~torchrl_oc.slot_training.pretrain_mae` resumes itself).

    Raises:
        FileNotFoundError: ``cfg.resume`` without a checkpoint in ``logdir``.
        FileExistsError: a new run in a ``logdir`` that holds one.
        ValueError: ``cfg.resume`` with options that differ from the stored run's (only those
            of :data:`~torchrl_oc.slot_training.config.RESUMABLE` may).
    """
    ckpt_path, mae_path = cfg.logdir / "checkpoint.pt", cfg.logdir / "mae_checkpoint.pt"
    if not cfg.resume:
        if ckpt_path.exists() or mae_path.exists():
            raise FileExistsError(
                f"{cfg.logdir} already holds a run; pass --resume or a new --logdir."
            )
        return None
    stored = next((f for f in (ckpt_path, mae_path) if f.is_file()), None)
    if stored is None:
        raise FileNotFoundError(f"--resume: no checkpoint at {ckpt_path}.")
    ckpt = torch.load(stored, weights_only=False)
    run_args = cfg.run_args()
    changed = {
        k for k, v in ckpt["args"].items() if k not in RESUMABLE and run_args.get(k, KeyError) != v
    }
    if changed:
        raise ValueError(
            f"--resume with options that differ from the run's: {sorted(changed)}; only "
            f"{sorted(RESUMABLE)} may change (start a new --logdir instead)."
        )
    return ckpt if stored == ckpt_path else None


class SlotTrainer:
    """Trains the slot model of a :class:`SlotTrainConfig` on uint8 episodes, resumably.

    Builds the model (:func:`~torchrl_oc.slot_training.build_slot_model`, seeded with
    ``cfg.seed``), its training data (:func:`~torchrl_oc.slot_training.prepare_training_data`:
    the frozen ViT's features computed once), Adam on the trainable parameters with
    :func:`~torchrl_oc.slot_training.lr_factor`'s warm-up and cosine schedule, and the
    generator of the batches and of the slot noise. :meth:`train_step` takes one step on a
    :func:`~torchrl_oc.slot_training.sample_batch` (``cfg.precision``'s autocast, gradient
    clipping); :meth:`state_dict` / :meth:`load_state_dict` continue it exactly.

    Args:
        cfg (SlotTrainConfig): the model and its optimisation.
        pixels (torch.Tensor): uint8 training episodes ``[E, T, H, W, 3]``.

    Keyword Args:
        vit_checkpoint (path, optional): the ViT weights of DINOSAUR and the video model.

    Examples:
        >>> cfg = SlotTrainConfig(num_slots=3, slot_dim=8, hidden=8, batch_size=2, total_steps=4)
        >>> pixels = torch.randint(0, 256, (2, 3, 16, 16, 3), dtype=torch.uint8)
        >>> trainer = SlotTrainer(cfg, pixels)
        >>> loss, images = trainer.train_step()
        >>> trainer.step, images, loss > 0
        (1, 2, True)
        >>> again = SlotTrainer(cfg, pixels)
        >>> again.load_state_dict(trainer.state_dict())
        >>> again.train_step()[0] == trainer.train_step()[0]
        True
    """

    def __init__(self, cfg: SlotTrainConfig, pixels: torch.Tensor, *, vit_checkpoint=None) -> None:
        self.cfg = cfg
        self.background = background_image(pixels)
        torch.manual_seed(cfg.seed)
        self.model = build_slot_model(cfg, pixels.shape[-3], vit_checkpoint=vit_checkpoint)
        self.data = prepare_training_data(self.model, pixels, self.background, cfg)
        params = [p for p in self.model.parameters() if p.requires_grad]
        self.optim = torch.optim.Adam(params, lr=cfg.lr)
        self.sched = torch.optim.lr_scheduler.LambdaLR(self.optim, lambda s: lr_factor(s, cfg))
        self.generator = torch.Generator().manual_seed(cfg.seed)
        self.dtype = resolve_precision(cfg.precision)  # None: fp32
        self.step = 0

    def train_step(self) -> tuple[float, int]:
        """One optimiser step on a sampled batch: ``(loss, images in the batch)``."""
        cfg, model = self.cfg, self.model
        model.train()
        batch = sample_batch(self.data, cfg, self.generator)  # frames (the video model: clips)
        dtype = self.dtype
        with torch.autocast("cpu", dtype=dtype or torch.bfloat16, enabled=dtype is not None):
            loss = train_loss(model, batch, self.background, cfg, self.generator)
        self.optim.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.grad_clip:
            torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
        self.optim.step()
        self.sched.step()
        self.step += 1
        return float(loss.detach()), batch.numel()

    def state_dict(self) -> dict:
        """The model, optimiser, schedule, generator and step (what a checkpoint holds)."""
        return {
            "model": self.model.state_dict(),
            "optim": self.optim.state_dict(),
            "sched": self.sched.state_dict(),
            "generator": self.generator.get_state(),
            "step": self.step,
        }

    def load_state_dict(self, state: dict) -> None:
        """Continue from :meth:`state_dict` (or a run's checkpoint, which holds it)."""
        self.model.load_state_dict(state["model"])
        self.optim.load_state_dict(state["optim"])
        self.sched.load_state_dict(state["sched"])
        self.generator.set_state(state["generator"])
        self.step = state["step"]
