"""A recurrent slot model for video in the style of SAVi / VideoSAUR.

Zadaianchuk, Seitzer et al., "Object-Centric Learning for Real-World Videos by Predicting
Temporal Feature Similarities" (VideoSAUR), NeurIPS 2023, https://arxiv.org/abs/2306.04829:
frozen ViT features, Slot Attention whose slots at frame t are initialised from the slots of
frame t-1 through a transformer predictor (SAVi, https://arxiv.org/abs/2111.12594), and a
SlotMixer decoder that outputs, for every patch, N similarity logits (for the temporal
similarity loss) and the patch's features (for feature reconstruction).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Literal, NamedTuple

import torch
from torch import nn

from torchrl_oc.modules.dinosaur import FeatureProjection
from torchrl_oc.modules.slot_attention import SlotAttention
from torchrl_oc.modules.slot_checkpoint import register_slot_model
from torchrl_oc.modules.slot_mixer_decoder import SlotMixerDecoder
from torchrl_oc.modules.vit_feature_extractor import ViTFeatureExtractor

__all__ = ["VideoSlotModel", "VideoSlotOutput"]


class VideoSlotOutput(NamedTuple):
    """What :class:`VideoSlotModel` returns, per frame (``[*B, ...]``) or per video
    (``[*B, T, ...]`` from :meth:`VideoSlotModel.forward_video`)."""

    similarity_logits: torch.Tensor
    """``[*B, N, N]``: for every patch, logits over the patches of the frame ``shift`` ahead."""
    recon_features: torch.Tensor
    """``[*B, N, F]`` decoded features."""
    masks: torch.Tensor
    """``[*B, K, h, w]`` decoder masks on the patch grid, summing to one over K."""
    slots: torch.Tensor
    """``[*B, K, slot_dim]`` slots."""
    attention: torch.Tensor
    """``[*B, K, h, w]`` Slot Attention's last attention."""
    features: torch.Tensor
    """``[*B, N, F]`` the frozen ViT features (Slot Attention's input and the losses' target)."""


@register_slot_model
class VideoSlotModel(nn.Module):
    """Recurrent slot model for video (VideoSAUR, https://arxiv.org/abs/2306.04829).

    One frame: ``features = vit(pixels)`` (frozen), ``slots = SlotAttention(proj(features),
    init)``, ``(similarity_logits, recon_features), masks = SlotMixerDecoder(slots)``. A video:
    :meth:`forward_video` initialises the slots of frame t with :meth:`predict_slots` of the
    slots of frame t-1 (a one-block transformer over the slots, or the identity without
    predictor); the first frame starts from sampled (or given) slots. Train with
    :class:`~torchrl_oc.objectives.TemporalSimilarityLoss` plus a weighted
    :class:`~torchrl_oc.objectives.FeatureReconstructionLoss`. In an env,
    :class:`~torchrl_oc.transforms.SlotEncoderTransform` with ``recurrent=True`` runs the same
    recurrence step by step.

    Args:
        extractor (ViTFeatureExtractor): the frozen feature extractor.
        projection (nn.Module): features -> Slot Attention inputs.
        slot_attention (SlotAttention): the grouping step.
        decoder (SlotMixerDecoder): with ``out_dim = N + F``.
        predictor (nn.Module, optional): slots ``[M, K, D]`` -> initial slots of the next frame.

    Examples:
        >>> import torch
        >>> model = VideoSlotModel.build(32, num_slots=4, slot_dim=16, patch_size=8, vit_dim=32,
        ...                              vit_depth=1, vit_heads=2, decoder_hidden=(32,))
        >>> video = torch.rand(2, 5, 3, 32, 32)  # [*B, T, C, H, W]
        >>> out = model.forward_video(video)
        >>> out.similarity_logits.shape, out.masks.shape, out.slots.shape
        (torch.Size([2, 5, 16, 16]), torch.Size([2, 5, 4, 4, 4]), torch.Size([2, 5, 4, 16]))
    """

    def __init__(
        self,
        extractor: ViTFeatureExtractor,
        projection: nn.Module,
        slot_attention: SlotAttention,
        decoder: SlotMixerDecoder,
        predictor: nn.Module | None = None,
    ) -> None:
        super().__init__()
        n, f = extractor.num_patches, extractor.feature_dim
        if decoder.num_patches != n or decoder.out_dim != n + f:
            raise ValueError(
                f"the decoder must have num_patches={n} and out_dim = N + F = {n + f} (similarity "
                f"logits and features), got {decoder.num_patches} and {decoder.out_dim}."
            )
        if decoder.slot_dim != slot_attention.dim:
            raise ValueError(
                f"decoder.slot_dim={decoder.slot_dim} must equal slot_attention.dim="
                f"{slot_attention.dim}."
            )
        self.extractor = extractor
        self.projection = projection
        self.slot_attention = slot_attention
        self.decoder = decoder
        self.predictor = predictor

    @classmethod
    def build(
        cls,
        image_size: int | Sequence[int],
        num_slots: int,
        *,
        slot_dim: int = 64,
        in_channels: int = 3,
        patch_size: int = 8,
        vit_dim: int = 96,
        vit_depth: int = 4,
        vit_heads: int = 3,
        features: Literal["tokens", "keys"] = "keys",
        vit_checkpoint: str | os.PathLike | None = None,
        predictor: bool = True,
        num_heads: int = 4,
        decoder_blocks: int = 2,
        decoder_hidden: Sequence[int] = (256, 256, 256),
        num_iterations: int = 2,
        slot_attention_style: Literal["locatello", "videosaur"] = "locatello",
    ) -> VideoSlotModel:
        """A VideoSAUR-style model around a small timm ViT.

        Args:
            image_size (int or (int, int)): ``(H, W)``, multiples of ``patch_size``.
            num_slots (int): default number of slots.

        Keyword Args:
            slot_dim (int): slot size. Defaults to 64.
            in_channels (int): image channels. Defaults to 3.
            patch_size, vit_dim, vit_depth, vit_heads: the ViT's sizes. Defaults to 8, 96, 4, 3.
            features (str): ``"keys"`` (VideoSAUR's best) or ``"tokens"`` of the last block.
            vit_checkpoint (path-like, optional): local file of the ViT's weights.
            predictor (bool): a one-block transformer predictor between frames. Defaults to
                ``True``.
            num_heads (int): heads of the predictor and of the decoder's allocator.
                Defaults to 4.
            decoder_blocks (int): allocator blocks. Defaults to 2.
            decoder_hidden (sequence of int): rendering MLP widths. Defaults to (256, 256, 256).
            num_iterations (int): Slot Attention iterations per frame. Defaults to 2.
            slot_attention_style (str): ``"locatello"`` or ``"videosaur"``, the authors'
                module settings (:meth:`SlotAttention.build`). Defaults to ``"locatello"``.

        Returns:
            VideoSlotModel: the model; ``build_kwargs`` omit ``vit_checkpoint``.
        """
        extractor = ViTFeatureExtractor.build(
            image_size,
            patch_size=patch_size,
            embed_dim=vit_dim,
            depth=vit_depth,
            num_heads=vit_heads,
            in_channels=in_channels,
            features=features,
            checkpoint=vit_checkpoint,
        )
        n, f = extractor.num_patches, extractor.feature_dim
        model = cls(
            extractor,
            FeatureProjection(f, slot_dim),
            SlotAttention.build(
                num_slots, slot_dim, num_iterations=num_iterations, style=slot_attention_style
            ),
            SlotMixerDecoder(
                slot_dim,
                n + f,
                n,
                num_blocks=decoder_blocks,
                num_heads=num_heads,
                hidden=tuple(decoder_hidden),
            ),
            nn.TransformerEncoderLayer(
                slot_dim,
                num_heads,
                dim_feedforward=4 * slot_dim,
                dropout=0.0,
                batch_first=True,
                norm_first=True,
            )
            if predictor
            else None,
        )
        model.build_kwargs = {
            "image_size": extractor.image_size,
            "num_slots": num_slots,
            "slot_dim": slot_dim,
            "in_channels": in_channels,
            "patch_size": patch_size,
            "vit_dim": vit_dim,
            "vit_depth": vit_depth,
            "vit_heads": vit_heads,
            "features": features,
            "predictor": predictor,
            "num_heads": num_heads,
            "decoder_blocks": decoder_blocks,
            "decoder_hidden": tuple(decoder_hidden),
            "num_iterations": num_iterations,
            "slot_attention_style": slot_attention_style,
        }
        return model

    def predict_slots(self, slots: torch.Tensor) -> torch.Tensor:
        """Initial slots of the next frame from the slots ``[*B, K, D]`` of this one."""
        if self.predictor is None:
            return slots
        batch, k, d = slots.shape[:-2], slots.shape[-2], slots.shape[-1]
        return self.predictor(slots.reshape(-1, k, d)).reshape(*batch, k, d)

    def group(
        self, pixels: torch.Tensor, slots: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Slots and Slot Attention's attention ``[*B, K, h, w]``, without decoding.

        The cheap path of :class:`~torchrl_oc.transforms.SlotEncoderTransform` with
        ``mask_source="attention"``.
        """
        slots, attention = self.slot_attention(self.projection(self.extractor(pixels)), slots)
        return slots, attention.reshape(*attention.shape[:-1], *self.extractor.grid_size)

    def forward(
        self,
        pixels: torch.Tensor | None,
        slots: torch.Tensor | None = None,
        *,
        features: torch.Tensor | None = None,
        num_slots: int | None = None,
        generator: torch.Generator | None = None,
    ) -> VideoSlotOutput:
        """One frame ``[*B, C, H, W]`` (floats in ``[0, 1]``) from initial ``slots`` (the
        prediction from the previous frame) or sampled ones; ``features`` ``[*B, N, F]``, when
        given, are grouped instead of the ViT's (``pixels`` is then not read).

        Returns:
            VideoSlotOutput: per-frame outputs.
        """
        if features is None:
            features = self.extractor(pixels)
        elif features.shape[-2:] != (self.extractor.num_patches, self.extractor.feature_dim):
            raise ValueError(
                f"features must be [*B, {self.extractor.num_patches}, "
                f"{self.extractor.feature_dim}] (patches, feature size), got {tuple(features.shape)}."
            )
        slots, attention = self.slot_attention(
            self.projection(features), slots, num_slots=num_slots, generator=generator
        )
        out, masks = self.decoder(slots)
        n, grid = self.extractor.num_patches, self.extractor.grid_size
        return VideoSlotOutput(
            out[..., :n],
            out[..., n:],
            masks.reshape(*masks.shape[:-1], *grid),
            slots,
            attention.reshape(*attention.shape[:-1], *grid),
            features,
        )

    def forward_video(
        self,
        video: torch.Tensor,
        slots: torch.Tensor | None = None,
        *,
        num_slots: int | None = None,
        generator: torch.Generator | None = None,
    ) -> VideoSlotOutput:
        """Run the recurrence over ``video`` ``[*B, T, C, H, W]``.

        Args:
            video (torch.Tensor): frames, floats in ``[0, 1]``.
            slots (torch.Tensor, optional): initial slots of the first frame ``[*B, K, D]``.

        Keyword Args:
            num_slots (int, optional): number of sampled first-frame slots.
            generator (torch.Generator, optional): for reproducible first-frame slots.

        Returns:
            VideoSlotOutput: every field stacked over time at dim ``-4`` of the images'
            batch, i.e. ``[*B, T, ...]``.
        """
        if video.ndim < 4:
            raise ValueError(f"video must be [*B, T, C, H, W], got shape {tuple(video.shape)}.")
        t_dim = video.ndim - 4
        outputs = []
        for t in range(video.shape[t_dim]):
            frame = video.select(t_dim, t)
            out = self(frame, slots, num_slots=num_slots if t == 0 else None, generator=generator)
            outputs.append(out)
            slots = self.predict_slots(out.slots)
        return VideoSlotOutput(*(torch.stack(field, t_dim) for field in zip(*outputs)))
