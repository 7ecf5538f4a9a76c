"""Spatial broadcast decoder: each slot is rendered separately, then the slots are alpha-composited.

Watters et al. 2019 (https://arxiv.org/abs/1901.07017) as used by Slot Attention (Locatello et al.
2020, https://arxiv.org/abs/2006.15055): every slot is tiled over a small grid, a soft position
embedding is added, transposed convolutions upsample it to the image size and produce per-slot
values (e.g. RGB) and an alpha logit; a softmax over slots of the alpha logits gives the masks,
and the reconstruction is the mask-weighted sum of the per-slot values.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn

from torchrl_oc.modules.soft_position_embedding import SoftPositionEmbedding

__all__ = ["SpatialBroadcastDecoder"]


def _pair(name: str, value: int | Sequence[int]) -> tuple[int, int]:
    pair = (value, value) if isinstance(value, int) else tuple(value)
    if len(pair) != 2 or not all(isinstance(v, int) and v >= 1 for v in pair):
        raise ValueError(f"{name} must be a positive int or a pair (height, width), got {value!r}.")
    return pair


class SpatialBroadcastDecoder(nn.Module):
    """Slots ``[*B, K, slot_dim]`` -> reconstruction, masks and per-slot values.

    The spatial broadcast decoder of Slot Attention (Locatello et al. 2020,
    https://arxiv.org/abs/2006.15055; Watters et al. 2019, https://arxiv.org/abs/1901.07017).
    Each slot is broadcast to ``broadcast_size``, gets a
    :class:`~torchrl_oc.modules.soft_position_embedding.SoftPositionEmbedding`, then passes
    through one ``ConvTranspose2d`` (``kernel_size``, ReLU) per entry of ``channels``; the first
    ``log2(output_size / broadcast_size)`` of them have stride 2, the rest stride 1. A final
    3x3 convolution outputs ``out_channels`` values plus one alpha logit per pixel.
    ``masks = softmax_K(alpha)`` and ``recon = sum_K masks * values``. The values are not
    squashed: train them against targets in the image's own range (e.g. pixels in ``[0, 1]``).

    Args:
        slot_dim (int): size of the last dim of the slots.
        output_size (int or (int, int)): image size ``(H, W)`` to render.

    Keyword Args:
        broadcast_size (int or (int, int), optional): grid the slots are tiled over; the output
            is this times a power of two. Defaults to 8 (the paper's CLEVR decoder);
            ``None`` broadcasts to ``output_size`` (its Multi-dSprites decoder, stride 1 only).
        channels (sequence of int): output channels of the transposed convolutions. Defaults to
            ``(64, 64, 64, 64)``.
        kernel_size (int): odd kernel size of the transposed convolutions. Defaults to 5.
        out_channels (int): values per pixel and slot. Defaults to 3 (RGB).
        final_kernel_size (int): odd kernel size of the final convolution. Defaults to 3. With
            ``broadcast_size=None`` and ``kernel_size=final_kernel_size=1`` the decoder is a
            per-pixel MLP of (slot, position), and :meth:`forward_at` renders chosen pixels only.

    Examples:
        >>> import torch
        >>> decoder = SpatialBroadcastDecoder(16, 32, broadcast_size=8, channels=(16, 16, 16))
        >>> recon, masks, values = decoder(torch.randn(2, 5, 4, 16))  # [*B, K, slot_dim]
        >>> recon.shape, masks.shape
        (torch.Size([2, 5, 3, 32, 32]), torch.Size([2, 5, 4, 32, 32]))
        >>> values.shape  # [*B, K, out_channels, H, W]
        torch.Size([2, 5, 4, 3, 32, 32])
        >>> bool(torch.allclose(masks.sum(-3), torch.ones(2, 5, 32, 32)))
        True
    """

    def __init__(
        self,
        slot_dim: int,
        output_size: int | Sequence[int],
        *,
        broadcast_size: int | Sequence[int] | None = 8,
        channels: Sequence[int] = (64, 64, 64, 64),
        kernel_size: int = 5,
        out_channels: int = 3,
        final_kernel_size: int = 3,
    ) -> None:
        super().__init__()
        for name, value in (("slot_dim", slot_dim), ("out_channels", out_channels)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}.")
        for name, value in (("kernel_size", kernel_size), ("final_kernel_size", final_kernel_size)):
            if not isinstance(value, int) or value < 1 or value % 2 == 0:
                raise ValueError(f"{name} must be a positive odd int, got {value!r}.")
        channels = tuple(channels)
        if not channels or not all(isinstance(c, int) and c >= 1 for c in channels):
            raise ValueError(
                f"channels must be a non-empty sequence of positive ints, got {channels}."
            )
        self.output_size = _pair("output_size", output_size)
        self.broadcast_size = (
            self.output_size if broadcast_size is None else _pair("broadcast_size", broadcast_size)
        )
        ratios = {o / b for o, b in zip(self.output_size, self.broadcast_size)}
        num_up = math.log2(ratios.pop()) if len(ratios) == 1 else -1.0
        if num_up < 0 or num_up != int(num_up) or num_up > len(channels):
            raise ValueError(
                f"output_size {self.output_size} must be broadcast_size {self.broadcast_size} "
                f"times the same power of two, at most 2**len(channels) = 2**{len(channels)}; "
                "change broadcast_size (e.g. output_size // 8) or add channels."
            )
        self.slot_dim = slot_dim
        self.out_channels = out_channels

        self.position_embedding = SoftPositionEmbedding(slot_dim)
        layers: list[nn.Module] = []
        prev, pad = slot_dim, kernel_size // 2
        for i, c in enumerate(channels):
            stride = 2 if i < int(num_up) else 1
            layers += [
                nn.ConvTranspose2d(
                    prev, c, kernel_size, stride=stride, padding=pad, output_padding=stride - 1
                ),
                nn.ReLU(),
            ]
            prev = c
        layers.append(
            nn.Conv2d(prev, out_channels + 1, final_kernel_size, padding=final_kernel_size // 2)
        )
        self.cnn = nn.Sequential(*layers)
        #: whether every pixel is rendered on its own (see :meth:`forward_at`)
        self.pointwise = (
            kernel_size == 1 and final_kernel_size == 1 and self.broadcast_size == self.output_size
        )

    def forward_at(
        self, slots: torch.Tensor, index: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Render only the pixels ``index`` (a per-pixel decoder's cheap training pass).

        Equal to :meth:`forward` read at those pixels, at ``P / (H * W)`` of its cost; needs a
        :attr:`pointwise` decoder (``broadcast_size=None``, ``kernel_size=1``,
        ``final_kernel_size=1``).

        Args:
            slots (torch.Tensor): ``[*B, K, slot_dim]``.
            index (torch.Tensor): ``[*B, P]`` int64 flat pixel indices ``row * W + col``.

        Returns:
            tuple[torch.Tensor, torch.Tensor]: ``recon`` ``[*B, P, out_channels]`` and ``masks``
            ``[*B, K, P]`` (sum to one over K).

        Examples:
            >>> import torch
            >>> decoder = SpatialBroadcastDecoder(
            ...     8, 16, broadcast_size=None, channels=(16,), kernel_size=1, final_kernel_size=1
            ... )
            >>> slots, index = torch.randn(2, 3, 8), torch.randint(0, 256, (2, 10))
            >>> recon_p, masks_p = decoder.forward_at(slots, index)
            >>> recon, masks, _ = decoder(slots)
            >>> bool(torch.allclose(recon_p, recon.flatten(-2).gather(-1, index[:, None].expand(-1, 3, -1)).transpose(1, 2), atol=1e-5))
            True
        """
        if not self.pointwise:
            raise ValueError(
                "forward_at needs a per-pixel decoder: build it with broadcast_size=None, "
                "kernel_size=1 and final_kernel_size=1."
            )
        if slots.ndim < 2 or slots.shape[-1] != self.slot_dim:
            raise ValueError(
                f"slots must be [*B, K, slot_dim={self.slot_dim}], got {tuple(slots.shape)}."
            )
        if index.dtype != torch.int64 or index.shape[:-1] != slots.shape[:-2]:
            raise ValueError(
                f"index must be int64 [*B, P] with *B = {tuple(slots.shape[:-2])}, got "
                f"{index.dtype} {tuple(index.shape)}."
            )
        batch, k, p = slots.shape[:-2], slots.shape[-2], index.shape[-1]
        emb = self.position_embedding.embedding(*self.output_size).flatten(1).t()  # [H*W, D]
        x = slots.reshape(-1, k, 1, self.slot_dim) + emb[index.reshape(-1, 1, p)].to(slots.dtype)
        for layer in self.cnn:
            if isinstance(layer, nn.ConvTranspose2d):
                x = nn.functional.linear(x, layer.weight[:, :, 0, 0].t(), layer.bias)
            elif isinstance(layer, nn.Conv2d):
                x = nn.functional.linear(x, layer.weight[:, :, 0, 0], layer.bias)
            else:
                x = layer(x)
        values, alpha = x[..., : self.out_channels], x[..., self.out_channels]  # [M, K, P, C]
        masks = alpha.softmax(dim=1)
        recon = (masks.unsqueeze(-1) * values).sum(dim=1)
        return recon.reshape(*batch, p, self.out_channels), masks.reshape(*batch, k, p)

    def forward(self, slots: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Render ``slots`` ``[*B, K, slot_dim]``.

        Returns:
            tuple[torch.Tensor, torch.Tensor, torch.Tensor]: ``recon`` ``[*B, out_channels, H, W]``,
            ``masks`` ``[*B, K, H, W]`` (sum to one over K) and the per-slot ``values``
            ``[*B, K, out_channels, H, W]``.
        """
        if slots.ndim < 2 or slots.shape[-1] != self.slot_dim or slots.shape[-2] < 1:
            raise ValueError(
                f"slots must be [*B, K, slot_dim] with K >= 1 and slot_dim={self.slot_dim}, got "
                f"shape {tuple(slots.shape)}."
            )
        batch, k = slots.shape[:-2], slots.shape[-2]
        h0, w0 = self.broadcast_size
        x = slots.reshape(-1, self.slot_dim, 1, 1).expand(-1, self.slot_dim, h0, w0)
        x = self.cnn(self.position_embedding(x))  # [M * K, out_channels + 1, H, W]
        x = x.reshape(-1, k, self.out_channels + 1, *self.output_size)
        values, alpha = x[:, :, : self.out_channels], x[:, :, self.out_channels]
        masks = alpha.softmax(dim=1)
        recon = (masks.unsqueeze(2) * values).sum(dim=1)
        return (
            recon.reshape(*batch, self.out_channels, *self.output_size),
            masks.reshape(*batch, k, *self.output_size),
            values.reshape(*batch, k, self.out_channels, *self.output_size),
        )
