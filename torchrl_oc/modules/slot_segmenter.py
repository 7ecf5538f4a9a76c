"""Slot Attention as a learned segmenter: its attention masks, rendered with each slot's mean colour.

Slot Attention (Locatello et al. 2020, https://arxiv.org/abs/2006.15055) groups feature tokens by
an iterated soft k-means; here its last attention, taken at full resolution (a stride-1 encoder,
or upsampled), *is* the segmentation, and the model is trained by reconstructing the image as
``sum_k mask_k * colour_k`` where ``colour_k`` is the mask-weighted mean input colour of slot
``k`` (the ``what`` of the slot encoder transform). There is no learned decoder: the loss is the
within-slot colour variance, so the encoder learns features whose slot clusters are
colour-uniform regions (objects in scenes of uniformly coloured objects), which trains in minutes
on a CPU where a broadcast decoder needs hours. Its limitation is the same: a multi-coloured
object (the Fetch arm) may take several slots.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from torchrl_oc.modules.cnn_encoder import CNNEncoder
from torchrl_oc.modules.slot_attention import SlotAttention
from torchrl_oc.modules.slot_autoencoder import SlotAutoencoderOutput
from torchrl_oc.modules.slot_checkpoint import register_slot_model

__all__ = ["SlotSegmenter"]


def _pair(value: int | Sequence[int]) -> tuple[int, int]:
    pair = (value, value) if isinstance(value, int) else tuple(value)
    if len(pair) != 2 or not all(isinstance(v, int) and v >= 1 for v in pair):
        raise ValueError(f"image_size must be a positive int or (height, width), got {value!r}.")
    return pair


@register_slot_model
class SlotSegmenter(nn.Module):
    """Slot Attention whose attention masks segment the image (no decoder).

    Locatello et al. 2020, https://arxiv.org/abs/2006.15055 (Slot Attention), trained like a
    differentiable k-means: ``recon = sum_k masks_k * colour_k`` with ``colour_k`` the
    mask-weighted mean of the input pixels; minimise ``mse(recon, pixels)``.

    Args:
        encoder (CNNEncoder): pixels -> tokens of size ``slot_attention.input_dim``.
        slot_attention (SlotAttention): groups the tokens into slots.
        image_size (int or (int, int)): ``(H, W)`` of the images.

    Examples:
        >>> import torch
        >>> model = SlotSegmenter.build(16, num_slots=3, slot_dim=8, hidden=8)
        >>> out = model(torch.rand(2, 3, 16, 16))
        >>> out.masks.shape, out.recon.shape, out.slots.shape
        (torch.Size([2, 3, 16, 16]), torch.Size([2, 3, 16, 16]), torch.Size([2, 3, 8]))
        >>> bool(torch.allclose(out.masks.sum(1), torch.ones(2, 16, 16)))
        True
    """

    def __init__(
        self, encoder: CNNEncoder, slot_attention: SlotAttention, image_size: int | Sequence[int]
    ) -> None:
        super().__init__()
        if encoder.out_dim != slot_attention.input_dim:
            raise ValueError(
                f"encoder.out_dim={encoder.out_dim} must equal slot_attention.input_dim="
                f"{slot_attention.input_dim}; build them with the same size."
            )
        self.encoder = encoder
        self.slot_attention = slot_attention
        self.image_size = _pair(image_size)

    @classmethod
    def build(
        cls,
        image_size: int | Sequence[int],
        num_slots: int,
        *,
        slot_dim: int = 32,
        hidden: int = 32,
        in_channels: int = 3,
        encoder_strides: Sequence[int] = (1, 1),
        encoder_kernel_size: int = 3,
        num_iterations: int = 3,
        slot_init: str = "gaussian",
    ) -> SlotSegmenter:
        """A model with ``len(encoder_strides)`` encoder convolutions of ``hidden`` channels.

        Args:
            image_size (int or (int, int)): ``(H, W)`` of the images.
            num_slots (int): default number of slots.

        Keyword Args:
            slot_dim (int): slot and token size. Defaults to 32.
            hidden (int): encoder channels. Defaults to 32.
            in_channels (int): image channels. Defaults to 3.
            encoder_strides (sequence of int): encoder strides; the masks are upsampled
                bilinearly from the feature map when their product is > 1. Defaults to (1, 1).
            encoder_kernel_size (int): encoder kernel. Defaults to 3.
            num_iterations (int): Slot Attention iterations. Defaults to 3.
            slot_init (str): ``"gaussian"`` (sampled initial slots) or ``"learned"`` (learned
                queries, BO-QSA); :class:`SlotAttention`'s ``init``. Defaults to ``"gaussian"``.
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
        model = cls(encoder, slot_attention, image_size)
        model.build_kwargs = {
            "image_size": model.image_size,
            "num_slots": num_slots,
            "slot_dim": slot_dim,
            "hidden": hidden,
            "in_channels": in_channels,
            "encoder_strides": encoder_strides,
            "encoder_kernel_size": encoder_kernel_size,
            "num_iterations": num_iterations,
            "slot_init": slot_init,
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
        """Segment ``pixels`` ``[*B, C, H, W]`` (floats in ``[0, 1]``).

        Returns:
            SlotAutoencoderOutput: ``recon`` (each slot's pixels painted with its mean colour),
            ``masks`` ``[*B, K, H, W]`` (the attention at image size), ``slots`` and the
            feature-map ``attention`` ``[*B, K, h, w]``.
        """
        if tuple(pixels.shape[-2:]) != self.image_size:
            raise ValueError(
                f"pixels are {tuple(pixels.shape[-2:])} (H, W) but the model was built for "
                f"{self.image_size}; resize the images or build the model for this size."
            )
        batch = pixels.shape[:-3]
        tokens = self.encoder(pixels)
        slots, attention = self.slot_attention(
            tokens, slots, num_slots=num_slots, generator=generator
        )
        h, w = self.encoder.output_size(*self.image_size)
        k = attention.shape[-2]
        attention = attention.reshape(-1, k, h, w)
        masks = attention
        if (h, w) != self.image_size:
            masks = nn.functional.interpolate(
                attention, size=self.image_size, mode="bilinear", align_corners=False
            )
            masks = masks / masks.sum(1, keepdim=True)
        flat = pixels.reshape(-1, *pixels.shape[-3:])
        mass = masks.sum((-2, -1)).unsqueeze(-1) + 1e-6  # [M, K, 1]
        colours = torch.einsum("mkhw,mchw->mkc", masks, flat.to(masks.dtype)) / mass
        recon = torch.einsum("mkhw,mkc->mchw", masks, colours)
        return SlotAutoencoderOutput(
            recon.reshape(*batch, *recon.shape[1:]),
            masks.reshape(*batch, k, *self.image_size),
            slots,
            attention.reshape(*batch, k, h, w),
        )
