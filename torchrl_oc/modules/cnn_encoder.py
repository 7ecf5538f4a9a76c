"""CNN feature extractor of Slot Attention: pixels -> feature tokens with a soft position embedding.

Locatello et al. 2020, https://arxiv.org/abs/2006.15055 (appendix, "Encoder"): a stack of
5x5 convolutions with ReLU, a soft position embedding added to the feature map, the map
flattened to ``N = h * w`` tokens, then LayerNorm and a two-layer MLP per token.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from torchrl_oc.modules.soft_position_embedding import SoftPositionEmbedding

__all__ = ["CNNEncoder"]


class CNNEncoder(nn.Module):
    """Pixels ``[*B, C, H, W]`` (float in ``[0, 1]``) -> feature tokens ``[*B, h * w, out_dim]``.

    The Slot Attention encoder (Locatello et al. 2020, https://arxiv.org/abs/2006.15055): the
    image is rescaled to ``[-1, 1]``, passed through ``len(channels)`` convolutions
    (``kernel_size``, "same" padding, the given ``strides``, ReLU), a
    :class:`~torchrl_oc.modules.soft_position_embedding.SoftPositionEmbedding` is added, and the
    ``h x w`` map is flattened row-major into tokens, followed by ``LayerNorm`` and an MLP
    ``Linear -> ReLU -> Linear``. Token ``n`` is feature-map position ``(n // w, n % w)``; see
    :meth:`output_size`.

    Args:
        in_channels (int): image channels. Defaults to 3 (RGB).

    Keyword Args:
        channels (sequence of int): output channels of each convolution. Defaults to
            ``(64, 64, 64, 64)`` (the paper's).
        kernel_size (int): odd convolution kernel size. Defaults to 5.
        strides (sequence of int, optional): stride of each convolution. Defaults to all 1 (the
            paper's; use e.g. ``(2, 1, 1, 1)`` for 4x fewer tokens).
        out_dim (int, optional): token size. Defaults to ``channels[-1]``.

    Examples:
        >>> import torch
        >>> encoder = CNNEncoder(channels=(16, 16), strides=(2, 1), out_dim=32)
        >>> pixels = torch.rand(2, 5, 3, 32, 32)  # [*B, 3, H, W], floats in [0, 1]
        >>> encoder(pixels).shape  # [*B, N, out_dim], N = 16 * 16
        torch.Size([2, 5, 256, 32])
        >>> encoder.output_size(32, 32)
        (16, 16)
    """

    def __init__(
        self,
        in_channels: int = 3,
        *,
        channels: Sequence[int] = (64, 64, 64, 64),
        kernel_size: int = 5,
        strides: Sequence[int] | None = None,
        out_dim: int | None = None,
    ) -> None:
        super().__init__()
        channels = tuple(channels)
        strides = (1,) * len(channels) if strides is None else tuple(strides)
        if not channels or not all(isinstance(c, int) and c >= 1 for c in channels):
            raise ValueError(
                f"channels must be a non-empty sequence of positive ints, got {channels}."
            )
        if len(strides) != len(channels) or not all(isinstance(s, int) and s >= 1 for s in strides):
            raise ValueError(
                f"strides must hold one positive int per convolution ({len(channels)}), got "
                f"{strides}."
            )
        if not isinstance(kernel_size, int) or kernel_size < 1 or kernel_size % 2 == 0:
            raise ValueError(f"kernel_size must be a positive odd int, got {kernel_size!r}.")
        if not isinstance(in_channels, int) or in_channels < 1:
            raise ValueError(f"in_channels must be a positive int, got {in_channels!r}.")
        out_dim = channels[-1] if out_dim is None else out_dim
        if not isinstance(out_dim, int) or out_dim < 1:
            raise ValueError(f"out_dim must be a positive int, got {out_dim!r}.")
        self.in_channels = in_channels
        self.kernel_size = kernel_size
        self.strides = strides
        self.out_dim = out_dim

        layers: list[nn.Module] = []
        prev = in_channels
        for c, s in zip(channels, strides):
            layers += [
                nn.Conv2d(prev, c, kernel_size, stride=s, padding=kernel_size // 2),
                nn.ReLU(),
            ]
            prev = c
        self.cnn = nn.Sequential(*layers)
        self.position_embedding = SoftPositionEmbedding(prev)
        self.norm = nn.LayerNorm(prev)
        self.mlp = nn.Sequential(nn.Linear(prev, out_dim), nn.ReLU(), nn.Linear(out_dim, out_dim))

    def output_size(self, height: int, width: int) -> tuple[int, int]:
        """Feature-map size ``(h, w)`` for an image of ``height x width``; ``N = h * w``."""
        pad = self.kernel_size // 2
        for s in self.strides:
            height = (height + 2 * pad - self.kernel_size) // s + 1
            width = (width + 2 * pad - self.kernel_size) // s + 1
        return height, width

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        """Encode ``pixels`` ``[*B, in_channels, H, W]``, floats in ``[0, 1]``.

        Returns:
            torch.Tensor: tokens ``[*B, N, out_dim]``, ``N = h * w`` (:meth:`output_size`).
        """
        if pixels.ndim < 3 or pixels.shape[-3] != self.in_channels:
            raise ValueError(
                f"pixels must be [*B, {self.in_channels}, H, W] (channels first), got shape "
                f"{tuple(pixels.shape)}. Move channels first (torchrl's ToTensorImage does) or "
                "build the encoder with the matching in_channels."
            )
        if not pixels.dtype.is_floating_point:
            raise ValueError(
                f"pixels must be floats in [0, 1], got dtype {pixels.dtype}; convert uint8 images "
                "with `pixels.float() / 255` (or torchrl's ToTensorImage)."
            )
        batch, (height, width) = pixels.shape[:-3], pixels.shape[-2:]
        x = pixels.reshape(-1, self.in_channels, height, width) * 2.0 - 1.0
        x = self.position_embedding(self.cnn(x))
        x = x.flatten(-2).transpose(-1, -2)  # [M, h * w, C]
        x = self.mlp(self.norm(x))
        return x.reshape(*batch, x.shape[-2], self.out_dim)
