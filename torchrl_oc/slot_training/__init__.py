"""Pre-training slot models on env frames: config, models, data, losses, MAE, evaluation, figure.

Slot Attention (Locatello et al. 2020, https://arxiv.org/abs/2006.15055) trained by pixel
reconstruction on the frames of :mod:`torchrl_oc.utils.slot_data` (``model="pixel"``), or
DINOSAUR (Seitzer et al. 2023, https://arxiv.org/abs/2209.14860) on the frozen features of a
small ViT pre-trained MAE-style (He et al. 2022, https://arxiv.org/abs/2111.06377) on the same
frames (``model="dinosaur"``: :func:`pretrain_mae`, then :func:`prepare_training_data` computes
the frozen features once and :func:`train_loss` reconstructs them). Small objects are most of
the difficulty on MultiObjectRearrange: a puck is ~1 % of a frame, so the mean pixel MSE hardly
sees it. Two levers here address that:

- a per-pixel MLP decoder trained on ``sample_pixels`` sampled pixels per image instead of the
  whole frame (:meth:`~torchrl_oc.modules.SpatialBroadcastDecoder.forward_at`: cheaper);
- of those pixels, a ``fg_fraction`` share is drawn in proportion to each pixel's distance
  from the per-pixel median of the training frames (the static background), so the
  reconstruction loss dwells on the arm and the pucks. No labels are used: the segmentation is
  read only by :func:`evaluate_slot_model`. For DINOSAUR the same weight is put on each
  patch's feature error (``fg_fraction`` of the patch's mean distance from the background).

A file per idea: :mod:`~torchrl_oc.slot_training.config` (:class:`SlotTrainConfig`,
:func:`lr_factor`), :mod:`~torchrl_oc.slot_training.models` (:func:`build_slot_model`),
:mod:`~torchrl_oc.slot_training.data` (background, pixel sampling, patch weights, batches),
:mod:`~torchrl_oc.slot_training.losses`, :mod:`~torchrl_oc.slot_training.mae`
(:func:`pretrain_mae`), :mod:`~torchrl_oc.slot_training.evaluation` (masks, FG-ARI / mBO),
:mod:`~torchrl_oc.slot_training.figures`, :mod:`~torchrl_oc.slot_training.pretrain` (a run's
frames, the resumable :class:`SlotTrainer`, the run-folder checks) and
:mod:`~torchrl_oc.slot_training.discovery` (the targets and timing record of an object-discovery
report). ``examples/pretrain_slots.py`` is the training loop (:class:`SlotPretrainConfig`, one
field a flag).
"""

from torchrl_oc.slot_training.config import (
    MAE_COLUMNS,
    RESUMABLE,
    SlotPretrainConfig,
    SlotTrainConfig,
    lr_factor,
    parse_pretrain_config,
)
from torchrl_oc.slot_training.data import (
    background_image,
    patch_weights,
    prepare_training_data,
    sample_batch,
    sample_pixel_index,
)
from torchrl_oc.slot_training.discovery import (
    DISCOVERY_TARGETS,
    TIMING_KEYS,
    latency_history,
    targets_met,
)
from torchrl_oc.slot_training.evaluation import evaluate_slot_model, paint_mean_colour, slot_masks
from torchrl_oc.slot_training.figures import save_slot_figure
from torchrl_oc.slot_training.losses import pixel_loss, train_loss, video_loss
from torchrl_oc.slot_training.mae import copy_vit_checkpoint, pretrain_mae
from torchrl_oc.slot_training.models import build_slot_model
from torchrl_oc.slot_training.pretrain import (
    PROGRESS_COLUMNS,
    SlotTrainer,
    load_or_collect_frames,
    resume_checkpoint,
)

__all__ = [
    "DISCOVERY_TARGETS",
    "MAE_COLUMNS",
    "PROGRESS_COLUMNS",
    "RESUMABLE",
    "SlotPretrainConfig",
    "SlotTrainConfig",
    "SlotTrainer",
    "TIMING_KEYS",
    "background_image",
    "build_slot_model",
    "copy_vit_checkpoint",
    "evaluate_slot_model",
    "latency_history",
    "load_or_collect_frames",
    "lr_factor",
    "paint_mean_colour",
    "parse_pretrain_config",
    "patch_weights",
    "pixel_loss",
    "prepare_training_data",
    "pretrain_mae",
    "resume_checkpoint",
    "sample_batch",
    "sample_pixel_index",
    "save_slot_figure",
    "slot_masks",
    "targets_met",
    "train_loss",
    "video_loss",
]
