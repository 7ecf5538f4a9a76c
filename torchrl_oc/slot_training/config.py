"""How a slot model is built and trained: :class:`SlotTrainConfig`, the learning-rate schedule,
and the options of a pre-training run of ``examples/pretrain_slots.py`` (:class:`SlotPretrainConfig`,
:func:`parse_pretrain_config`)."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

import tyro

from torchrl_oc.modules.slot_attention import SlotAttention
from torchrl_oc.utils.cli import parse_dataclass
from torchrl_oc.utils.precision import check_precision

__all__ = [
    "MAE_COLUMNS",
    "RESUMABLE",
    "SlotPretrainConfig",
    "SlotTrainConfig",
    "lr_factor",
    "parse_pretrain_config",
]

#: the columns of ``mae_progress.csv`` (:func:`pretrain_mae`)
MAE_COLUMNS = ("step", "loss", "held_out_loss", "images_per_s", "wall_time_s")


@dataclasses.dataclass
class SlotTrainConfig:
    """How to build and train a slot model (every field is recorded in the checkpoint)."""

    model: Literal["pixel", "dinosaur", "video"] = "pixel"
    """``"pixel"``: Slot Attention on CNN features, pixel reconstruction; ``"dinosaur"``:
    :class:`~torchrl_oc.modules.Dinosaur` on a frozen MAE-pre-trained ViT, feature
    reconstruction; ``"video"``: :class:`~torchrl_oc.modules.VideoSlotModel` on the same ViT,
    recurrent over ``clip_length`` consecutive frames, temporal similarity loss plus
    ``feature_weight`` times feature reconstruction (VideoSAUR)."""
    num_slots: int = 10
    """slots; 4 pucks + arm + table + its grey borders need 7 at least (with 8, two pucks of a
    4-puck scene often share one); Fetch's multi-coloured arm takes more."""
    slot_dim: int = 32
    """slot and token size."""
    hidden: int = 16
    """encoder channels."""
    encoder_strides: tuple[int, ...] = (1, 1)
    """one stride per 3x3 encoder convolution (the feature map is 64 / prod(strides) wide)."""
    encoder_kernel_size: int = 3
    """encoder kernel."""
    decoder: Literal["pixel_mlp", "broadcast8", "mean_colour"] = "mean_colour"
    """``pixel_mlp``: per-pixel MLP of (slot, position), trainable on sampled pixels;
    ``broadcast8``: the paper's 8x8 broadcast + transposed convolutions (whole frames only);
    ``mean_colour``: no decoder, :class:`~torchrl_oc.modules.slot_segmenter.SlotSegmenter`
    (attention masks painted with each slot's mean colour; whole frames)."""
    decoder_hidden: int = 32
    """decoder channels (DINOSAUR: width of its MLP patch decoder)."""
    decoder_layers: int = 3
    """decoder hidden layers (DINOSAUR: of its MLP patch decoder)."""
    num_iterations: int = 3
    """Slot Attention iterations."""
    slot_init: Literal["gaussian", "learned"] = "learned"
    """initial slots: ``gaussian`` (sampled, Slot Attention) or ``learned`` (K learned queries,
    BO-QSA: the grouping then does not depend on a draw)."""
    slot_attention: Literal["locatello", "videosaur"] = "locatello"
    """dinosaur / video: Slot Attention's module settings, ``locatello`` (Locatello et al.) or
    ``videosaur`` (the authors' DINOSAUR / VideoSAUR code: MLP 4x the slot size, initial slots
    N(0, 1 / slot_dim), GRU state the LayerNorm-ed slots; ``SlotAttention.build``)."""
    batch_size: int = 16
    """images per step."""
    lr: float = 1e-3
    """peak Adam learning rate."""
    warmup_steps: int = 200
    """linear warm-up steps."""
    total_steps: int = 6000
    """training steps; the learning rate decays with a cosine to 10 % of its peak at the end."""
    sample_pixels: int = 0
    """pixels per image in the reconstruction loss (0: the whole frame; > 0 needs pixel_mlp)."""
    fg_fraction: float = 0.5
    """share of the sampled pixels drawn in proportion to their distance from the background
    (whole frames: each pixel's loss weight is ``1 - f + f * d / mean(d)``, d that distance)."""
    grad_clip: float = 1.0
    """gradient-norm clip (0: none)."""
    precision: Literal["auto", "bf16", "fp32"] = "auto"
    """autocast of the forward pass (:func:`torchrl_oc.utils.precision.resolve_precision`):
    ``auto`` is bf16 where the host has native bf16 (AMX / AVX512-BF16), else fp32; ``bf16``
    forces it (slow where emulated); ``fp32`` never."""
    seed: int = 0
    """seed of the model, the batches and the slot noise."""
    # DINOSAUR: the ViT and its MAE pre-training
    patch_size: int = 4
    """ViT patch size (a puck is ~5x5 pixels of a 64x64 frame: 4 gives a 16x16 grid)."""
    vit_dim: int = 64
    """ViT token size."""
    vit_depth: int = 3
    """ViT blocks."""
    vit_heads: int = 4
    """ViT attention heads."""
    vit_features: Literal["tokens", "keys"] = "tokens"
    """what DINOSAUR groups and reconstructs: the last block's ``tokens`` or attention ``keys``."""
    centre_features: bool = False
    """DINOSAUR / video: the decoder reconstructs each patch's features minus their mean at that
    patch over the training frames (the static scene taken out, so the slots have to explain
    what moves and differs; not in the papers); Slot Attention still reads the raw features."""
    vit_checkpoint: str = ""
    """a local file of ViT weights of these sizes to use instead of MAE pre-training ("": pre-train
    one with :func:`pretrain_mae`)."""
    mae_steps: int = 2000
    """MAE pre-training steps of the ViT."""
    mae_batch_size: int = 16
    """images per MAE step."""
    mae_lr: float = 1e-3
    """peak MAE learning rate (the same warm-up and cosine schedule over ``mae_steps``)."""
    mae_mask_ratio: float = 0.75
    """share of the patches the MAE masks."""
    mae_decoder_dim: int = 64
    """MAE decoder width."""
    mae_decoder_depth: int = 1
    """MAE decoder blocks."""
    # the video model (VideoSAUR)
    clip_length: int = 4
    """video: consecutive frames per training clip (the slots carried from frame to frame)."""
    sim_temperature: float = 0.075
    """video: temperature of the temporal similarity targets (VideoSAUR's MOVi value)."""
    feature_weight: float = 0.1
    """video: weight of the feature reconstruction next to the temporal similarity loss."""
    mixer_blocks: int = 2
    """video: transformer blocks of the SlotMixer decoder's allocator."""

    def check(self) -> None:
        """Raise ``ValueError`` / ``NotImplementedError`` for an unusable config."""
        if self.model not in ("pixel", "dinosaur", "video"):
            raise ValueError(f"unknown model {self.model!r}; choose pixel, dinosaur or video.")
        check_precision(self.precision)
        if self.slot_init not in ("gaussian", "learned"):
            raise ValueError(f"unknown slot_init {self.slot_init!r}; choose gaussian or learned.")
        if self.slot_attention not in SlotAttention.STYLES:
            raise ValueError(
                f"unknown slot_attention {self.slot_attention!r}; choose one of "
                f"{list(SlotAttention.STYLES)}."
            )
        if self.model in ("dinosaur", "video"):
            self._check_vit()
        elif self.slot_attention != "locatello":
            raise ValueError(
                f"slot_attention={self.slot_attention!r} is for model dinosaur or video; the "
                "pixel models take the default (--slot-attention locatello)."
            )
        if self.decoder not in ("pixel_mlp", "broadcast8", "mean_colour"):
            raise ValueError(
                f"unknown decoder {self.decoder!r}; choose pixel_mlp, broadcast8 or mean_colour."
            )
        for name in (
            "num_slots",
            "slot_dim",
            "hidden",
            "decoder_hidden",
            "decoder_layers",
            "num_iterations",
            "batch_size",
            "total_steps",
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an int >= 1, got {value!r}.")
        for name in ("warmup_steps", "sample_pixels"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"{name} must be an int >= 0, got {value!r}.")
        if not (math.isfinite(self.lr) and self.lr > 0):
            raise ValueError(f"lr must be a positive number, got {self.lr!r}.")
        if not 0.0 <= self.fg_fraction <= 1.0:
            raise ValueError(f"fg_fraction must be in [0, 1], got {self.fg_fraction!r}.")
        if self.sample_pixels and self.decoder != "pixel_mlp":
            raise ValueError(
                "sample_pixels > 0 needs decoder='pixel_mlp' (a convolutional decoder renders "
                "whole frames); pass sample_pixels=0 for broadcast8 and mean_colour."
            )

    def _check_vit(self) -> None:
        if self.slot_init != "gaussian":
            raise ValueError(
                f"model={self.model!r} has Gaussian initial slots only (Dinosaur.build, "
                "VideoSlotModel.build); pass slot_init='gaussian' (--slot-init gaussian)."
            )
        if self.sample_pixels:
            raise ValueError(
                f"model={self.model!r} reconstructs every patch; pass sample_pixels=0."
            )
        if self.model == "video":
            for name, low in (("clip_length", 2), ("mixer_blocks", 1)):
                value = getattr(self, name)
                if isinstance(value, bool) or not isinstance(value, int) or value < low:
                    raise ValueError(f"{name} must be an int >= {low}, got {value!r}.")
            if self.slot_dim % 4:
                raise ValueError(
                    f"model='video' needs slot_dim divisible by 4 (heads), got {self.slot_dim}."
                )
            if not self.sim_temperature > 0 or not self.feature_weight >= 0:
                raise ValueError("sim_temperature must be > 0 and feature_weight >= 0.")
        if self.vit_features not in ("tokens", "keys"):
            raise ValueError(f"vit_features must be 'tokens' or 'keys', got {self.vit_features!r}.")
        for name in (
            "patch_size",
            "vit_dim",
            "vit_depth",
            "vit_heads",
            "mae_batch_size",
            "mae_decoder_dim",
            "mae_decoder_depth",
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an int >= 1, got {value!r}.")
        if self.vit_dim % self.vit_heads:
            raise ValueError(
                f"vit_dim={self.vit_dim} must be divisible by vit_heads={self.vit_heads}."
            )
        if not self.vit_checkpoint and (
            isinstance(self.mae_steps, bool)
            or not isinstance(self.mae_steps, int)
            or self.mae_steps < 1
        ):
            raise ValueError(f"mae_steps must be an int >= 1, got {self.mae_steps!r}.")
        if not (math.isfinite(self.mae_lr) and self.mae_lr > 0):
            raise ValueError(f"mae_lr must be a positive number, got {self.mae_lr!r}.")
        if not 0.0 < self.mae_mask_ratio < 1.0:
            raise ValueError(f"mae_mask_ratio must be in (0, 1), got {self.mae_mask_ratio!r}.")
        if self.vit_checkpoint and not Path(self.vit_checkpoint).expanduser().is_file():
            raise FileNotFoundError(f"vit_checkpoint: no file at {self.vit_checkpoint}.")


def lr_factor(step: int, cfg: SlotTrainConfig, *, mae: bool = False) -> float:
    """Linear warm-up over ``warmup_steps``, then a cosine from 1 to 0.1 at ``total_steps``
    (``mae=True``: at ``mae_steps``, the warm-up capped at a tenth of them)."""
    total = cfg.mae_steps if mae else cfg.total_steps
    warmup = min(cfg.warmup_steps, total // 10) if mae else cfg.warmup_steps
    if step < warmup:
        return (step + 1) / warmup
    span = max(total - warmup, 1)
    progress = min((step - warmup) / span, 1.0)
    return 0.1 + 0.45 * (1.0 + math.cos(math.pi * progress))


#: options that may differ between a run and its resumption (``--resume``)
RESUMABLE = frozenset({"resume", "eval_every", "progress", "stop_at"})


@dataclasses.dataclass
class SlotPretrainConfig(SlotTrainConfig):
    """A pre-training run of ``examples/pretrain_slots.py``: a :class:`SlotTrainConfig` (the
    model and its optimisation), the frames it trains on and where it writes; one field a flag.

    The frames are random-policy episodes of ``MultiObjectRearrange`` with ``n_objects`` pucks
    (:func:`~torchrl_oc.utils.slot_data.collect_slot_frames`: training episodes with seed 0,
    held-out ones with seed 1), or the ``train.pt`` / ``eval.pt`` of ``frames``.
    ``total_steps`` follows ``steps``. :meth:`train_config` is the model's part (what the
    checkpoint records), :meth:`run_args` every option (``config.json``).

    Examples:
        >>> cfg = parse_pretrain_config(["--logdir", "runs/slots/demo", "--steps", "100",
        ...                              "--robot-rgba", "0.08", "0.08", "0.08", "1"])
        >>> cfg.total_steps, cfg.robot_rgba, cfg.train_config().total_steps
        (100, (0.08, 0.08, 0.08, 1.0), 100)
        >>> cfg.run_args()["logdir"], cfg.run_args()["n_objects"]
        ('runs/slots/demo', [2, 3, 4])
    """

    total_steps: tyro.conf.Suppress[int] = 3000
    """training steps (set from ``steps``)."""
    logdir: Path = tyro.MISSING
    """the run's folder: config.json, train.pt / eval.pt (the frames collected), progress.csv,
    checkpoint.pt, and at the end slots.pt and slots.png (ViT models: also mae_progress.csv,
    vit.pt)."""
    steps: int = 3000
    """training steps; the learning rate decays with a cosine to 10 % of its peak at the end."""
    eval_every: int = 250
    """steps between evaluations on the held-out frames (a progress.csv row and a checkpoint)."""
    resume: bool = False
    """continue from logdir/checkpoint.pt (or logdir/mae_checkpoint.pt) exactly."""
    stop_at: int | None = None
    """checkpoint and stop at this step (continue later with --resume)."""
    progress: bool = True
    """show a tqdm bar."""
    n_objects: tuple[int, ...] = (2, 3, 4)
    """puck counts of the collected episodes (1 to 4 each)."""
    train_episodes: int = 40
    """training episodes per puck count."""
    eval_episodes: int = 4
    """held-out episodes per puck count (evaluation only)."""
    episode_steps: int = 40
    """frames per episode (the reset frame and episode_steps - 1 random steps)."""
    image_size: int = 64
    """rendered frame size (pixels, square)."""
    camera_zoom: float = 1.25
    """MultiObjectRearrange(camera_zoom=...)."""
    robot_rgba: tuple[float, float, float, float] | None = None
    """draw the robot in this one colour (MultiObjectRearrange(robot_rgba=...)); None: Fetch's
    own colours."""
    scene: Literal["plain", "textured"] = "plain"
    """MultiObjectRearrange(scene=...): textured is the hard scene (textures, clutter, light)."""
    scene_seed: int = 0
    """the textured scene's texture set."""
    frames: Path | None = None
    """a folder with the train.pt / eval.pt of save_slot_frames, used instead of collecting."""

    def __post_init__(self) -> None:
        self.total_steps = self.steps
        self.encoder_strides = tuple(self.encoder_strides)
        self.n_objects = tuple(self.n_objects)
        if self.robot_rgba is not None:
            self.robot_rgba = tuple(float(v) for v in self.robot_rgba)
        if self.logdir is not tyro.MISSING:
            self.logdir = Path(self.logdir)
        if self.frames is not None:
            self.frames = Path(self.frames)

    def train_config(self) -> SlotTrainConfig:
        """The model and optimisation part: a :class:`SlotTrainConfig` of these values."""
        return SlotTrainConfig(
            **{f.name: getattr(self, f.name) for f in dataclasses.fields(SlotTrainConfig)}
        )

    def env_kwargs(self) -> dict[str, Any]:
        """The ``MultiObjectRearrange`` keywords of the collected frames."""
        kwargs: dict[str, Any] = {"image_size": self.image_size, "camera_zoom": self.camera_zoom}
        if self.robot_rgba is not None:
            kwargs["robot_rgba"] = self.robot_rgba
        if self.scene != "plain":
            kwargs.update(scene=self.scene, scene_seed=self.scene_seed)
        return kwargs

    def run_args(self) -> dict[str, Any]:
        """Every option as JSON values (paths as strings, tuples as lists): ``config.json``,
        and what ``--resume`` compares with the stored run's."""
        out = {}
        for f in dataclasses.fields(self):
            if f.name == "total_steps":
                continue
            value = getattr(self, f.name)
            if isinstance(value, Path):
                value = str(value)
            elif isinstance(value, tuple):
                value = list(value)
            out[f.name] = value
        return out

    def check(self) -> None:
        """Raise ``ValueError`` / ``FileNotFoundError`` for an unusable run (before anything is
        written)."""
        if self.logdir is tyro.MISSING:
            raise ValueError("logdir is required (--logdir PATH).")
        super().check()
        for name in ("steps", "eval_every", "train_episodes", "eval_episodes", "image_size"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an int >= 1, got {value!r}.")
        if self.episode_steps < 2:
            raise ValueError(f"episode_steps must be >= 2, got {self.episode_steps}.")
        if self.stop_at is not None and self.stop_at < 1:
            raise ValueError(f"stop_at must be >= 1, got {self.stop_at}.")
        if not self.n_objects or not all(1 <= n <= 4 for n in self.n_objects):
            raise ValueError(f"n_objects must be puck counts in 1..4, got {self.n_objects}.")
        if not self.camera_zoom > 0:
            raise ValueError(f"camera_zoom must be > 0, got {self.camera_zoom}.")
        if self.scene not in ("plain", "textured"):
            raise ValueError(f"unknown scene {self.scene!r}; choose plain or textured.")
        if self.frames is not None and not all(
            (self.frames / name).is_file() for name in ("train.pt", "eval.pt")
        ):
            raise FileNotFoundError(f"frames {self.frames} lacks train.pt and eval.pt.")


def _check_pretrain_config(cfg: SlotPretrainConfig, parser) -> None:
    try:
        cfg.check()
    except (ValueError, NotImplementedError, FileNotFoundError) as err:
        parser.error(str(err))


def parse_pretrain_config(
    argv: list[str] | None = None,
    *,
    presets: Mapping[str, Mapping[str, Any]] | None = None,
    description: str | None = None,
) -> SlotPretrainConfig:
    """A checked :class:`SlotPretrainConfig` from command-line flags (and ``--preset NAME``);
    a bad option exits with status 2 and the reason, as argparse does."""
    return parse_dataclass(
        SlotPretrainConfig,
        argv,
        description=description or "Pre-train a slot encoder on MultiObjectRearrange frames.",
        check=_check_pretrain_config,
        presets=presets,
    )
