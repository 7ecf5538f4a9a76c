"""Soft position embedding: a learned linear map of the pixel coordinates, added to features.

Slot Attention (Locatello et al. 2020, https://arxiv.org/abs/2006.15055, appendix) adds to every
feature map position a linear projection of its four boundary distances ``(y, x, 1 - y, 1 - x)``
in ``[0, 1]``; the encoder uses it on the CNN output and the spatial broadcast decoder on the
broadcast slots. The grid is built for the input's resolution, so one embedding serves any size.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["SoftPositionEmbedding", "coordinate_grid"]


def coordinate_grid(
    height: int, width: int, *, device=None, dtype: torch.dtype | None = None
) -> torch.Tensor:
    """The ``[4, height, width]`` grid ``(y, x, 1 - y, 1 - x)`` with coordinates in ``[0, 1]``.

    Args:
        height (int): number of rows.
        width (int): number of columns.

    Keyword Args:
        device: device of the grid.
        dtype (torch.dtype, optional): dtype of the grid (default: torch's default float dtype).

    Returns:
        torch.Tensor: ``[4, height, width]``; a single row or column sits at coordinate 0.

    Examples:
        >>> coordinate_grid(2, 3)[:2]
        tensor([[[0.0000, 0.0000, 0.0000],
                 [1.0000, 1.0000, 1.0000]],
        <BLANKLINE>
                [[0.0000, 0.5000, 1.0000],
                 [0.0000, 0.5000, 1.0000]]])
    """
    ys = torch.linspace(0.0, 1.0, height, device=device, dtype=dtype)
    xs = torch.linspace(0.0, 1.0, width, device=device, dtype=dtype)
    y, x = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack((y, x, 1.0 - y, 1.0 - x))


class SoftPositionEmbedding(nn.Module):
    """Adds ``Linear(4 -> channels)`` of the coordinate grid to a ``[*B, channels, H, W]`` map.

    Locatello et al. 2020, https://arxiv.org/abs/2006.15055 (``SoftPositionEmbed``).

    Args:
        channels (int): number of feature channels.

    Examples:
        >>> import torch
        >>> embed = SoftPositionEmbedding(8)
        >>> embed(torch.zeros(2, 5, 8, 4, 6)).shape  # any leading batch shape, any H, W
        torch.Size([2, 5, 8, 4, 6])
    """

    def __init__(self, channels: int) -> None:
        super().__init__()
        if isinstance(channels, bool) or not isinstance(channels, int) or channels < 1:
            raise ValueError(f"channels must be a positive int, got {channels!r}.")
        self.channels = channels
        self.proj = nn.Linear(4, channels)

    def embedding(self, height: int, width: int) -> torch.Tensor:
        """The ``[channels, height, width]`` embedding added by :meth:`forward`."""
        weight = self.proj.weight
        grid = coordinate_grid(height, width, device=weight.device, dtype=weight.dtype)
        return self.proj(grid.permute(1, 2, 0)).permute(2, 0, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Return ``x + embedding``, for ``x`` of shape ``[*B, channels, H, W]``."""
        if x.ndim < 3 or x.shape[-3] != self.channels:
            raise ValueError(
                f"Expected a feature map [*B, {self.channels}, H, W], got shape {tuple(x.shape)}."
            )
        return x + self.embedding(x.shape[-2], x.shape[-1]).to(x.dtype)
