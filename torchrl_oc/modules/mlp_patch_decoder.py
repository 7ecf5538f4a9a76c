"""DINOSAUR's MLP patch decoder: slots -> reconstructed patch features and per-patch slot masks.

Seitzer et al., "Bridging the Gap to Real-World Object-Centric Learning", ICLR 2023,
https://arxiv.org/abs/2209.14860: each slot is broadcast to the N patch positions, a learned
position embedding is added, a shared MLP maps every (slot, patch) to a feature vector and an
alpha logit, and the reconstruction is the sum of the features weighted by the softmax over
slots of the alpha logits. It is trained to reconstruct frozen ViT patch features.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

__all__ = ["MLPPatchDecoder"]


class MLPPatchDecoder(nn.Module):
    """Slots ``[*B, K, slot_dim]`` -> features ``[*B, N, feature_dim]`` and masks ``[*B, K, N]``.

    The DINOSAUR decoder (Seitzer et al. 2023, https://arxiv.org/abs/2209.14860, sec. 3 and
    appendix): ``MLP(slot_k + pos_n) = (y_kn, alpha_kn)``, ``masks = softmax_K(alpha)``,
    ``recon_n = sum_k masks_kn * y_kn``. The position embedding ``[N, slot_dim]`` is learned, so
    the number of patches is fixed at construction.

    Args:
        slot_dim (int): size of the last dim of the slots.
        feature_dim (int): size of the features to reconstruct (e.g. the ViT's token size).
        num_patches (int): number of patch tokens N.

    Keyword Args:
        hidden (sequence of int): hidden widths of the MLP (ReLU). Defaults to
            ``(1024, 1024, 1024)`` (the paper's).

    Examples:
        >>> import torch
        >>> decoder = MLPPatchDecoder(16, 32, num_patches=64, hidden=(64, 64))
        >>> recon, masks, values = decoder(torch.randn(2, 5, 4, 16))  # [*B, K, slot_dim]
        >>> recon.shape, masks.shape, values.shape
        (torch.Size([2, 5, 64, 32]), torch.Size([2, 5, 4, 64]), torch.Size([2, 5, 4, 64, 32]))
        >>> bool(torch.allclose(masks.sum(-2), torch.ones(2, 5, 64)))
        True
    """

    def __init__(
        self,
        slot_dim: int,
        feature_dim: int,
        num_patches: int,
        *,
        hidden: Sequence[int] = (1024, 1024, 1024),
    ) -> None:
        super().__init__()
        for name, value in (
            ("slot_dim", slot_dim),
            ("feature_dim", feature_dim),
            ("num_patches", num_patches),
        ):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}.")
        hidden = tuple(hidden)
        if not all(isinstance(h, int) and h >= 1 for h in hidden):
            raise ValueError(f"hidden must be a sequence of positive ints, got {hidden}.")
        self.slot_dim = slot_dim
        self.feature_dim = feature_dim
        self.num_patches = num_patches
        self.position_embedding = nn.Parameter(torch.randn(num_patches, slot_dim) * 0.02)
        layers: list[nn.Module] = []
        prev = slot_dim
        for h in hidden:
            layers += [nn.Linear(prev, h), nn.ReLU()]
            prev = h
        layers.append(nn.Linear(prev, feature_dim + 1))
        self.mlp = nn.Sequential(*layers)

    def forward(self, slots: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Decode ``slots`` ``[*B, K, slot_dim]``.

        Returns:
            tuple[torch.Tensor, torch.Tensor, torch.Tensor]: ``recon`` ``[*B, N, feature_dim]``,
            ``masks`` ``[*B, K, N]`` (sum to one over K) and the per-slot features
            ``[*B, K, N, feature_dim]``.
        """
        if slots.ndim < 2 or slots.shape[-1] != self.slot_dim or slots.shape[-2] < 1:
            raise ValueError(
                f"slots must be [*B, K, slot_dim] with K >= 1 and slot_dim={self.slot_dim}, got "
                f"shape {tuple(slots.shape)}."
            )
        x = self.mlp(slots.unsqueeze(-2) + self.position_embedding)  # [*B, K, N, F + 1]
        values, alpha = x[..., : self.feature_dim], x[..., self.feature_dim]
        masks = alpha.softmax(dim=-2)
        recon = (masks.unsqueeze(-1) * values).sum(dim=-3)
        return recon, masks, values
