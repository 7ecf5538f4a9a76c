"""DINOSAUR: Slot Attention on frozen ViT features, trained to reconstruct those features.

Seitzer et al., "Bridging the Gap to Real-World Object-Centric Learning", ICLR 2023,
https://arxiv.org/abs/2209.14860: a frozen self-supervised ViT gives patch features; a LayerNorm
and a two-layer MLP map them to Slot Attention's inputs (no extra position encoding: the ViT's
features carry it); an MLP patch decoder reconstructs the features from the slots, and its
alpha masks segment the image at patch resolution. Train with
:class:`~torchrl_oc.objectives.FeatureReconstructionLoss`.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Literal, NamedTuple

import torch
from torch import nn

from torchrl_oc.modules.mlp_patch_decoder import MLPPatchDecoder
from torchrl_oc.modules.slot_attention import SlotAttention
from torchrl_oc.modules.slot_checkpoint import register_slot_model
from torchrl_oc.modules.vit_feature_extractor import ViTFeatureExtractor

__all__ = ["Dinosaur", "DinosaurOutput", "FeatureProjection"]


class FeatureProjection(nn.Module):
    """``LayerNorm -> Linear -> ReLU -> Linear``: ViT features to Slot Attention inputs.

    DINOSAUR's (https://arxiv.org/abs/2209.14860) MLP on the features before grouping.

    Args:
        in_dim (int): feature size.
        out_dim (int): Slot Attention input size.

    Keyword Args:
        hidden (int, optional): hidden width. Defaults to ``2 * in_dim``.
    """

    def __init__(self, in_dim: int, out_dim: int, *, hidden: int | None = None) -> None:
        super().__init__()
        hidden = 2 * in_dim if hidden is None else hidden
        self.net = nn.Sequential(
            nn.LayerNorm(in_dim), nn.Linear(in_dim, hidden), nn.ReLU(), nn.Linear(hidden, out_dim)
        )

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return self.net(features)


class DinosaurOutput(NamedTuple):
    """What :class:`Dinosaur` returns (a tuple, so ``TensorDictModule`` can wrap it)."""

    recon_features: torch.Tensor
    """``[*B, N, F]`` decoded features."""
    masks: torch.Tensor
    """``[*B, K, h, w]`` decoder masks on the patch grid, summing to one over K."""
    slots: torch.Tensor
    """``[*B, K, slot_dim]`` slots."""
    attention: torch.Tensor
    """``[*B, K, h, w]`` Slot Attention's last attention."""
    features: torch.Tensor
    """``[*B, N, F]`` the frozen ViT features (the reconstruction target)."""


@register_slot_model
class Dinosaur(nn.Module):
    """DINOSAUR (Seitzer et al. 2023, https://arxiv.org/abs/2209.14860).

    ``features = vit(pixels)`` (frozen), ``slots = SlotAttention(FeatureProjection(features))``,
    ``recon_features, masks = MLPPatchDecoder(slots)``; trained by
    ``mse(recon_features, features)``. Use :meth:`build` for a model from a few sizes.

    Args:
        extractor (ViTFeatureExtractor): the frozen feature extractor.
        projection (nn.Module): features ``[*B, N, F]`` -> tokens ``[*B, N, input_dim]``.
        slot_attention (SlotAttention): groups the tokens into slots.
        decoder (MLPPatchDecoder): slots -> features of size F on the N patches.

    Examples:
        >>> import torch
        >>> model = Dinosaur.build(32, num_slots=4, slot_dim=16, patch_size=8, vit_dim=32,
        ...                        vit_depth=1, vit_heads=2, decoder_hidden=(32,))
        >>> out = model(torch.rand(2, 3, 32, 32))
        >>> out.recon_features.shape, out.features.shape, out.masks.shape
        (torch.Size([2, 16, 32]), torch.Size([2, 16, 32]), torch.Size([2, 4, 4, 4]))
        >>> loss = torch.nn.functional.mse_loss(out.recon_features, out.features)
    """

    def __init__(
        self,
        extractor: ViTFeatureExtractor,
        projection: nn.Module,
        slot_attention: SlotAttention,
        decoder: MLPPatchDecoder,
    ) -> None:
        super().__init__()
        if decoder.feature_dim != extractor.feature_dim:
            raise ValueError(
                f"decoder.feature_dim={decoder.feature_dim} must equal the extractor's "
                f"feature_dim={extractor.feature_dim}."
            )
        if decoder.num_patches != extractor.num_patches:
            raise ValueError(
                f"decoder.num_patches={decoder.num_patches} must equal the extractor's "
                f"num_patches={extractor.num_patches}."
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
        features: Literal["tokens", "keys"] = "tokens",
        vit_checkpoint: str | os.PathLike | None = None,
        decoder_hidden: Sequence[int] = (256, 256, 256),
        num_iterations: int = 3,
        slot_attention_style: Literal["locatello", "videosaur"] = "locatello",
    ) -> Dinosaur:
        """A DINOSAUR model around a small timm ViT.

        Args:
            image_size (int or (int, int)): ``(H, W)``, multiples of ``patch_size``.
            num_slots (int): default number of slots.

        Keyword Args:
            slot_dim (int): slot size. Defaults to 64.
            in_channels (int): image channels. Defaults to 3.
            patch_size, vit_dim, vit_depth, vit_heads: the ViT's sizes (see
                :meth:`ViTFeatureExtractor.build`). Defaults to 8, 96, 4, 3.
            features (str): ``"tokens"`` or ``"keys"`` of the last block. Defaults to
                ``"tokens"``.
            vit_checkpoint (path-like, optional): local file of the ViT's weights (e.g. from
                MAE pre-training on the env's frames). Defaults to a random ViT.
            decoder_hidden (sequence of int): MLP decoder widths. Defaults to (256, 256, 256).
            num_iterations (int): Slot Attention iterations. Defaults to 3.
            slot_attention_style (str): ``"locatello"`` or ``"videosaur"``, the authors'
                module settings (:meth:`SlotAttention.build`). Defaults to ``"locatello"``.

        Returns:
            Dinosaur: the model. Its ``build_kwargs`` omit ``vit_checkpoint``: a slot checkpoint
            holds the ViT's weights itself.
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
        slot_attention = SlotAttention.build(
            num_slots, slot_dim, num_iterations=num_iterations, style=slot_attention_style
        )
        model = cls(
            extractor,
            FeatureProjection(extractor.feature_dim, slot_dim),
            slot_attention,
            MLPPatchDecoder(
                slot_dim,
                extractor.feature_dim,
                extractor.num_patches,
                hidden=tuple(decoder_hidden),
            ),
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
            "decoder_hidden": tuple(decoder_hidden),
            "num_iterations": num_iterations,
            "slot_attention_style": slot_attention_style,
        }
        return model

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
    ) -> DinosaurOutput:
        """Encode, group and decode ``pixels`` ``[*B, C, H, W]`` (floats in ``[0, 1]``).

        Args:
            pixels (torch.Tensor): the images.
            slots (torch.Tensor, optional): initial slots ``[*B, K, slot_dim]``.

        Keyword Args:
            features (torch.Tensor, optional): ``[*B, N, F]`` patch features to group instead
                of the ViT's (``pixels`` is then not read and may be ``None``): for features
                computed once, or known ones (``benchmarks/object_discovery_dinosaur_check.py``).
            num_slots (int, optional): number of sampled slots (without ``slots``).
            generator (torch.Generator, optional): for reproducible sampled slots.

        Returns:
            DinosaurOutput: ``(recon_features, masks, slots, attention, features)``.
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
        recon, masks, _ = self.decoder(slots)
        grid = self.extractor.grid_size
        return DinosaurOutput(
            recon,
            masks.reshape(*masks.shape[:-1], *grid),
            slots,
            attention.reshape(*attention.shape[:-1], *grid),
            features,
        )
