"""SlotMixer decoder (OSRT / VideoSAUR): one decoding pass, slots mixed per patch, then an MLP.

Sajjadi et al., "Object Scene Representation Transformer", NeurIPS 2022,
https://arxiv.org/abs/2206.06922, as used by VideoSAUR (Zadaianchuk, Seitzer et al., NeurIPS
2023, https://arxiv.org/abs/2306.04829): learned per-patch position queries pass through a small
transformer (the "allocator") that self-attends and cross-attends to the slots; each patch query
then takes a softmax over the slots (the masks), mixes the slots with these weights, adds its
position embedding, and an MLP renders the patch's output. Unlike the MLP patch decoder it
decodes all slots in one pass (2-3x less memory).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

__all__ = ["SlotMixerDecoder"]


class SlotMixerDecoder(nn.Module):
    """Slots ``[*B, K, slot_dim]`` -> outputs ``[*B, N, out_dim]`` and masks ``[*B, K, N]``.

    The SlotMixer decoder (Sajjadi et al. 2022, https://arxiv.org/abs/2206.06922; VideoSAUR,
    https://arxiv.org/abs/2306.04829). Queries: a learned position embedding ``[N, slot_dim]``,
    refined by ``num_blocks`` pre-norm ``nn.TransformerDecoderLayer`` blocks with the
    (LayerNorm-ed) slots as memory. Masks: ``softmax_K(q_n . k_k / sqrt(slot_dim))`` with
    ``q = W_q LN(queries)``, ``k = W_k LN(slots)``. Output: ``MLP(sum_k masks_kn slot_k + pos_n)``
    (ReLU hidden layers, linear output). For VideoSAUR's similarity loss ``out_dim`` is N (one
    logit per target patch), optionally plus the feature size for feature reconstruction.

    Args:
        slot_dim (int): size of the slots (also of the queries).
        out_dim (int): size of each patch's output.
        num_patches (int): N.

    Keyword Args:
        num_blocks (int): allocator blocks. Defaults to 2.
        num_heads (int): attention heads of the allocator. Defaults to 4.
        hidden (sequence of int): hidden widths of the rendering MLP. Defaults to
            ``(1024, 1024, 1024)`` (the paper's).

    Examples:
        >>> import torch
        >>> decoder = SlotMixerDecoder(16, 32, num_patches=64, num_blocks=1, num_heads=2,
        ...                            hidden=(64,))
        >>> out, masks = decoder(torch.randn(2, 5, 4, 16))  # [*B, K, slot_dim]
        >>> out.shape, masks.shape
        (torch.Size([2, 5, 64, 32]), torch.Size([2, 5, 4, 64]))
        >>> bool(torch.allclose(masks.sum(-2), torch.ones(2, 5, 64)))
        True
    """

    def __init__(
        self,
        slot_dim: int,
        out_dim: int,
        num_patches: int,
        *,
        num_blocks: int = 2,
        num_heads: int = 4,
        hidden: Sequence[int] = (1024, 1024, 1024),
    ) -> None:
        super().__init__()
        for name, value in (
            ("slot_dim", slot_dim),
            ("out_dim", out_dim),
            ("num_patches", num_patches),
            ("num_blocks", num_blocks),
            ("num_heads", num_heads),
        ):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}.")
        if slot_dim % num_heads:
            raise ValueError(f"slot_dim={slot_dim} must be divisible by num_heads={num_heads}.")
        hidden = tuple(hidden)
        if not all(isinstance(h, int) and h >= 1 for h in hidden):
            raise ValueError(f"hidden must be a sequence of positive ints, got {hidden}.")
        self.slot_dim = slot_dim
        self.out_dim = out_dim
        self.num_patches = num_patches
        self.position_embedding = nn.Parameter(torch.randn(num_patches, slot_dim) * slot_dim**-0.5)
        layer = nn.TransformerDecoderLayer(
            slot_dim,
            num_heads,
            dim_feedforward=4 * slot_dim,
            dropout=0.0,
            batch_first=True,
            norm_first=True,
        )
        self.allocator = nn.TransformerDecoder(layer, num_blocks)
        self.norm_memory = nn.LayerNorm(slot_dim)
        self.norm_q = nn.LayerNorm(slot_dim)
        self.norm_k = nn.LayerNorm(slot_dim)
        self.to_q = nn.Linear(slot_dim, slot_dim, bias=False)
        self.to_k = nn.Linear(slot_dim, slot_dim, bias=False)
        layers: list[nn.Module] = []
        prev = slot_dim
        for h in hidden:
            layers += [nn.Linear(prev, h), nn.ReLU()]
            prev = h
        layers.append(nn.Linear(prev, out_dim))
        self.renderer = nn.Sequential(*layers)

    def forward(self, slots: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Decode ``slots`` ``[*B, K, slot_dim]``.

        Returns:
            tuple[torch.Tensor, torch.Tensor]: outputs ``[*B, N, out_dim]`` and masks
            ``[*B, K, N]`` (sum to one over K).
        """
        if slots.ndim < 2 or slots.shape[-1] != self.slot_dim or slots.shape[-2] < 1:
            raise ValueError(
                f"slots must be [*B, K, slot_dim] with K >= 1 and slot_dim={self.slot_dim}, got "
                f"shape {tuple(slots.shape)}."
            )
        batch, k = slots.shape[:-2], slots.shape[-2]
        slots = slots.reshape(-1, k, self.slot_dim)
        pos = self.position_embedding.expand(slots.shape[0], -1, -1)
        queries = self.allocator(pos, self.norm_memory(slots))
        q = self.to_q(self.norm_q(queries))  # [M, N, D]
        keys = self.to_k(self.norm_k(slots))  # [M, K, D]
        masks = (torch.einsum("mnd,mkd->mnk", q, keys) * self.slot_dim**-0.5).softmax(-1)
        mixed = torch.einsum("mnk,mkd->mnd", masks, slots) + pos
        out = self.renderer(mixed)
        return (
            out.reshape(*batch, self.num_patches, self.out_dim),
            masks.transpose(-1, -2).reshape(*batch, k, self.num_patches),
        )
