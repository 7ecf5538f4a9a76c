"""Pixel slot autoencoder: CNN encoder -> Slot Attention -> spatial broadcast decoder.

The object-discovery model of Locatello et al. 2020, https://arxiv.org/abs/2006.15055, trained
by pixel reconstruction (MSE between ``recon`` and the input); its decoder masks segment the
image into objects.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import torch
from torch import nn

from torchrl_oc.modules.cnn_encoder import CNNEncoder
from torchrl_oc.modules.slot_attention import SlotAttention
from torchrl_oc.modules.slot_checkpoint import register_slot_model
from torchrl_oc.modules.spatial_broadcast_decoder import SpatialBroadcastDecoder

__all__ = ["SlotAutoencoder", "SlotAutoencoderOutput"]


class SlotAutoencoderOutput(NamedTuple):
    """What :class:`SlotAutoencoder` returns (a tuple, so ``TensorDictModule`` can wrap it)."""

    recon: torch.Tensor
    """``[*B, C, H, W]`` reconstruction (the mask-weighted sum of the per-slot images)."""
    masks: torch.Tensor
    """``[*B, K, H, W]`` decoder alpha masks, summing to one over K."""
    slots: torch.Tensor
    """``[*B, K, slot_dim]`` slots."""
    attention: torch.Tensor
    """``[*B, K, h, w]`` Slot Attention's last attention on the encoder's feature map."""


@register_slot_model
class SlotAutoencoder(nn.Module):
    """Slot Attention pixel autoencoder (Locatello et al. 2020, https://arxiv.org/abs/2006.15055).

    Composes a :class:`~torchrl_oc.modules.cnn_encoder.CNNEncoder`, a
    :class:`~torchrl_oc.modules.slot_attention.SlotAttention` and a
    :class:`~torchrl_oc.modules.spatial_broadcast_decoder.SpatialBroadcastDecoder`; it is trained
    by minimising ``mse(recon, pixels)``. Use :meth:`build` for a model from a few sizes.

    Args:
        encoder (CNNEncoder): pixels -> tokens of size ``slot_attention.input_dim``.
        slot_attention (SlotAttention): groups the tokens into slots.
        decoder (SpatialBroadcastDecoder): renders slots of size ``slot_attention.dim`` at the
            image size, with ``encoder.in_channels`` values per pixel.

    Examples:
        >>> import torch
        >>> model = SlotAutoencoder.build(32, num_slots=4, slot_dim=16, hidden=16)
        >>> pixels = torch.rand(2, 3, 3, 32, 32)  # [*B, 3, H, W] in [0, 1]
        >>> out = model(pixels)
        >>> out.recon.shape, out.masks.shape
        (torch.Size([2, 3, 3, 32, 32]), torch.Size([2, 3, 4, 32, 32]))
        >>> out.slots.shape, out.attention.shape  # attention on the 16x16 feature map
        (torch.Size([2, 3, 4, 16]), torch.Size([2, 3, 4, 16, 16]))
        >>> loss = torch.nn.functional.mse_loss(out.recon, pixels)
        >>> model(pixels, num_slots=6).masks.shape  # more slots at inference
        torch.Size([2, 3, 6, 32, 32])
    """

    def __init__(
        self, encoder: CNNEncoder, slot_attention: SlotAttention, decoder: SpatialBroadcastDecoder
    ) -> None:
        super().__init__()
        if encoder.out_dim != slot_attention.input_dim:
            raise ValueError(
                f"encoder.out_dim={encoder.out_dim} must equal slot_attention.input_dim="
                f"{slot_attention.input_dim}; build them with the same size."
            )
        if slot_attention.dim != decoder.slot_dim:
            raise ValueError(
                f"slot_attention.dim={slot_attention.dim} must equal decoder.slot_dim="
                f"{decoder.slot_dim}."
            )
        if decoder.out_channels != encoder.in_channels:
            raise ValueError(
                f"decoder.out_channels={decoder.out_channels} must equal encoder.in_channels="
                f"{encoder.in_channels} to reconstruct the image."
            )
        self.encoder = encoder
        self.slot_attention = slot_attention
        self.decoder = decoder

    @classmethod
    def build(
        cls,
        image_size: int | Sequence[int],
        num_slots: int,
        *,
        slot_dim: int = 64,
        hidden: int = 64,
        in_channels: int = 3,
        encoder_strides: Sequence[int] = (2, 1, 1, 1),
        broadcast_size: int | Sequence[int] | None = 8,
        num_iterations: int = 3,
        slot_init: str = "gaussian",
        encoder_kernel_size: int = 5,
        decoder_kernel_size: int = 5,
        decoder_layers: int = 4,
        decoder_hidden: int | None = None,
    ) -> SlotAutoencoder:
        """A model with 4 encoder convolutions and 4 decoder transposed convolutions.

        Args:
            image_size (int or (int, int)): ``(H, W)`` of the images.
            num_slots (int): default number of slots.

        Keyword Args:
            slot_dim (int): slot and token size. Defaults to 64.
            hidden (int): channels of every (transposed) convolution. Defaults to 64.
            in_channels (int): image channels. Defaults to 3.
            encoder_strides (sequence of 4 int): encoder strides. Defaults to ``(2, 1, 1, 1)``.
            broadcast_size (int or (int, int), optional): decoder broadcast grid. Defaults to 8.
            num_iterations (int): Slot Attention iterations. Defaults to 3.
            slot_init (str): ``"gaussian"`` (sampled initial slots) or ``"learned"`` (learned
                queries, BO-QSA); :class:`SlotAttention`'s ``init``. Defaults to ``"gaussian"``.
            encoder_kernel_size (int): encoder convolution kernel. Defaults to 5.
            decoder_kernel_size (int): decoder transposed-convolution kernel. Defaults to 5;
                1 with ``broadcast_size=None`` gives a per-pixel MLP decoder (its final
                convolution is then 1x1 too) that can be trained on sampled pixels
                (:meth:`SpatialBroadcastDecoder.forward_at`).
            decoder_layers (int): decoder transposed convolutions. Defaults to 4.
            decoder_hidden (int, optional): their channels. Defaults to ``hidden``.

        Returns:
            SlotAutoencoder: the model.
        """
        encoder_strides = tuple(encoder_strides)
        encoder = CNNEncoder(
            in_channels,
            channels=(hidden,) * len(encoder_strides),
            kernel_size=encoder_kernel_size,
            strides=encoder_strides,
            out_dim=slot_dim,
        )
        slot_attention = SlotAttention(
            num_slots, slot_dim, num_iterations=num_iterations, init=slot_init
        )
        decoder = SpatialBroadcastDecoder(
            slot_dim,
            image_size,
            broadcast_size=broadcast_size,
            channels=(hidden if decoder_hidden is None else decoder_hidden,) * decoder_layers,
            kernel_size=decoder_kernel_size,
            out_channels=in_channels,
            final_kernel_size=1 if decoder_kernel_size == 1 else 3,
        )
        model = cls(encoder, slot_attention, decoder)
        # what :func:`~torchrl_oc.modules.slot_checkpoint.save_slot_model` stores to rebuild it
        model.build_kwargs = {
            "image_size": tuple(decoder.output_size),
            "num_slots": num_slots,
            "slot_dim": slot_dim,
            "hidden": hidden,
            "in_channels": in_channels,
            "encoder_strides": encoder_strides,
            "broadcast_size": broadcast_size,
            "num_iterations": num_iterations,
            "slot_init": slot_init,
            "encoder_kernel_size": encoder_kernel_size,
            "decoder_kernel_size": decoder_kernel_size,
            "decoder_layers": decoder_layers,
            "decoder_hidden": decoder_hidden,
        }
        return model

    def forward(
        self,
        pixels: torch.Tensor,
        slots: torch.Tensor | None = None,
        *,
        num_slots: int | None = None,
        generator: torch.Generator | None = None,
    ) -> SlotAutoencoderOutput:
        """Encode, group and reconstruct ``pixels``.

        Args:
            pixels (torch.Tensor): ``[*B, C, H, W]`` floats in ``[0, 1]``, ``(H, W)`` the
                decoder's ``output_size``.
            slots (torch.Tensor, optional): initial slots ``[*B, K, slot_dim]`` (recurrent use);
                sampled when omitted.

        Keyword Args:
            num_slots (int, optional): number of sampled slots (without ``slots``).
            generator (torch.Generator, optional): for reproducible sampled slots.

        Returns:
            SlotAutoencoderOutput: ``(recon, masks, slots, attention)``.
        """
        if tuple(pixels.shape[-2:]) != self.decoder.output_size:
            raise ValueError(
                f"pixels are {tuple(pixels.shape[-2:])} (H, W) but the decoder renders "
                f"{self.decoder.output_size}; resize the images (torchrl's Resize) or build the "
                "model for this size."
            )
        tokens = self.encoder(pixels)
        slots, attention = self.slot_attention(
            tokens, slots, num_slots=num_slots, generator=generator
        )
        recon, masks, _ = self.decoder(slots)
        h, w = self.encoder.output_size(*pixels.shape[-2:])
        return SlotAutoencoderOutput(
            recon, masks, slots, attention.reshape(*attention.shape[:-1], h, w)
        )
