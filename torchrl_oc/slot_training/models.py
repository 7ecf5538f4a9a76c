"""The slot model a :class:`~torchrl_oc.slot_training.SlotTrainConfig` describes."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from torchrl_oc.modules import Dinosaur, SlotAutoencoder, VideoSlotModel
from torchrl_oc.modules.slot_segmenter import SlotSegmenter
from torchrl_oc.slot_training.config import SlotTrainConfig

__all__ = ["build_slot_model"]


def build_slot_model(
    cfg: SlotTrainConfig,
    image_size: int | Sequence[int],
    *,
    vit_checkpoint: str | Path | None = None,
) -> SlotAutoencoder | SlotSegmenter | Dinosaur:
    """The :class:`~torchrl_oc.modules.SlotAutoencoder` (or ``SlotSegmenter``, or ``Dinosaur``)
    ``cfg`` describes.

    Keyword Args:
        vit_checkpoint (path, optional): DINOSAUR's ViT weights (e.g. from :func:`pretrain_mae`);
            a random ViT without.

    Examples:
        >>> cfg = SlotTrainConfig(decoder="pixel_mlp", encoder_strides=(1, 2), slot_dim=8, hidden=8)
        >>> model = build_slot_model(cfg, 16)
        >>> model.decoder.pointwise, model.encoder.output_size(16, 16)
        (True, (8, 8))
        >>> type(build_slot_model(SlotTrainConfig(slot_dim=8, hidden=8), 16)).__name__  # default
        'SlotSegmenter'
        >>> cfg = SlotTrainConfig(model="dinosaur", slot_init="gaussian", vit_dim=16, vit_heads=2)
        >>> build_slot_model(cfg, 16).extractor.grid_size  # patch_size 4
        (4, 4)
    """
    cfg.check()
    if cfg.model == "video":
        return VideoSlotModel.build(
            image_size,
            cfg.num_slots,
            slot_dim=cfg.slot_dim,
            patch_size=cfg.patch_size,
            vit_dim=cfg.vit_dim,
            vit_depth=cfg.vit_depth,
            vit_heads=cfg.vit_heads,
            features=cfg.vit_features,
            vit_checkpoint=vit_checkpoint,
            predictor=True,
            num_heads=4,
            decoder_blocks=cfg.mixer_blocks,
            decoder_hidden=(cfg.decoder_hidden,) * cfg.decoder_layers,
            num_iterations=cfg.num_iterations,
            slot_attention_style=cfg.slot_attention,
        )
    if cfg.model == "dinosaur":
        return Dinosaur.build(
            image_size,
            cfg.num_slots,
            slot_dim=cfg.slot_dim,
            patch_size=cfg.patch_size,
            vit_dim=cfg.vit_dim,
            vit_depth=cfg.vit_depth,
            vit_heads=cfg.vit_heads,
            features=cfg.vit_features,
            vit_checkpoint=vit_checkpoint,
            decoder_hidden=(cfg.decoder_hidden,) * cfg.decoder_layers,
            num_iterations=cfg.num_iterations,
            slot_attention_style=cfg.slot_attention,
        )
    if cfg.decoder == "mean_colour":
        return SlotSegmenter.build(
            image_size,
            cfg.num_slots,
            slot_dim=cfg.slot_dim,
            hidden=cfg.hidden,
            encoder_strides=tuple(cfg.encoder_strides),
            encoder_kernel_size=cfg.encoder_kernel_size,
            num_iterations=cfg.num_iterations,
            slot_init=cfg.slot_init,
        )
    if cfg.decoder == "pixel_mlp":
        dec = {"broadcast_size": None, "decoder_kernel_size": 1}
    else:
        dec = {"broadcast_size": 8, "decoder_kernel_size": 5}
    return SlotAutoencoder.build(
        image_size,
        cfg.num_slots,
        slot_dim=cfg.slot_dim,
        hidden=cfg.hidden,
        encoder_strides=tuple(cfg.encoder_strides),
        encoder_kernel_size=cfg.encoder_kernel_size,
        num_iterations=cfg.num_iterations,
        slot_init=cfg.slot_init,
        decoder_layers=cfg.decoder_layers,
        decoder_hidden=cfg.decoder_hidden,
        **dec,
    )
