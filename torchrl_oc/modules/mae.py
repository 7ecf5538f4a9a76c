"""Masked autoencoder (MAE) pre-training of a small timm ViT on an env's own frames.

He et al., "Masked Autoencoders Are Scalable Vision Learners", CVPR 2022,
https://arxiv.org/abs/2111.06377. No pretrained weights can be downloaded here, and VideoSAUR
(https://arxiv.org/abs/2306.04829) reports that in-domain MAE features nearly match ImageNet ones
for object discovery (FG-ARI 70.6 vs 72.8 on MOVi-E). The encoder *is* a timm
``VisionTransformer``: save ``mae.vit.state_dict()`` and load it into
:class:`~torchrl_oc.modules.ViTFeatureExtractor` (``checkpoint=``) or
:meth:`~torchrl_oc.modules.Dinosaur.build` (``vit_checkpoint=``) with the same sizes.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import torch
from timm.models.vision_transformer import Block, VisionTransformer
from torch import nn

__all__ = ["MaskedAutoencoder", "MaskedAutoencoderOutput"]


class MaskedAutoencoderOutput(NamedTuple):
    """What :class:`MaskedAutoencoder` returns."""

    loss: torch.Tensor
    """scalar: MSE on the masked patches."""
    prediction: torch.Tensor
    """``[M, N, patch * patch * C]`` predicted patch pixels (normalised per patch with
    ``norm_pix_loss``)."""
    mask: torch.Tensor
    """``[M, N]`` bool, ``True`` for the masked (predicted) patches."""


class MaskedAutoencoder(nn.Module):
    """MAE (He et al. 2022, https://arxiv.org/abs/2111.06377) around a timm ViT encoder.

    A random ``mask_ratio`` of the patches of each image is dropped; the ViT encodes the visible
    ones (with the class token); a small transformer decoder gets the encoded tokens plus a
    learned mask token at every dropped position (with its own position embedding) and predicts
    the pixels of every patch; the loss is the MSE on the dropped patches, against pixels
    normalised per patch (``norm_pix_loss``, the paper's better variant). Images enter the ViT
    as ``2 * pixels - 1``, the default normalisation of
    :class:`~torchrl_oc.modules.ViTFeatureExtractor`.

    Args:
        vit (VisionTransformer): the encoder to pre-train (class token, learned position
            embedding, fixed image size), e.g. from :meth:`build`.

    Keyword Args:
        decoder_dim (int): decoder width. Defaults to 64.
        decoder_depth (int): decoder blocks. Defaults to 2.
        decoder_heads (int): decoder heads. Defaults to 4.
        mask_ratio (float): fraction of patches masked. Defaults to 0.75.
        norm_pix_loss (bool): normalise each target patch. Defaults to ``True``.

    Examples:
        >>> import torch
        >>> mae = MaskedAutoencoder.build(32, patch_size=8, embed_dim=32, depth=1, num_heads=2)
        >>> out = mae(torch.rand(4, 3, 32, 32))  # floats in [0, 1]
        >>> out.loss.backward()
        >>> out.prediction.shape, int(out.mask.sum(-1)[0])  # 12 of 16 patches masked
        (torch.Size([4, 16, 192]), 12)
        >>> state = mae.vit.state_dict()  # torch.save it; load with ViTFeatureExtractor.build
    """

    def __init__(
        self,
        vit: VisionTransformer,
        *,
        decoder_dim: int = 64,
        decoder_depth: int = 2,
        decoder_heads: int = 4,
        mask_ratio: float = 0.75,
        norm_pix_loss: bool = True,
    ) -> None:
        super().__init__()
        if not isinstance(vit, VisionTransformer):
            raise TypeError(f"vit must be a timm VisionTransformer, got {type(vit).__name__}.")
        if vit.cls_token is None or vit.num_prefix_tokens != 1 or vit.no_embed_class:
            raise ValueError(
                "the ViT needs one class token with its own position embedding (timm defaults)."
            )
        if not 0.0 < mask_ratio < 1.0:
            raise ValueError(f"mask_ratio must be in (0, 1), got {mask_ratio!r}.")
        self.vit = vit
        self.mask_ratio = float(mask_ratio)
        self.norm_pix_loss = bool(norm_pix_loss)
        self.patch_size = vit.patch_embed.patch_size
        self.num_patches = vit.patch_embed.num_patches
        self.in_channels = vit.patch_embed.proj.in_channels
        self.image_size = tuple(vit.patch_embed.img_size)
        self.decoder_embed = nn.Linear(vit.embed_dim, decoder_dim)
        self.mask_token = nn.Parameter(torch.zeros(1, 1, decoder_dim))
        self.decoder_pos_embed = nn.Parameter(
            torch.randn(1, self.num_patches + 1, decoder_dim) * 0.02
        )
        self.decoder_blocks = nn.Sequential(
            *(Block(decoder_dim, decoder_heads, mlp_ratio=4.0) for _ in range(decoder_depth))
        )
        self.decoder_norm = nn.LayerNorm(decoder_dim)
        ph, pw = self.patch_size
        self.decoder_pred = nn.Linear(decoder_dim, ph * pw * self.in_channels)
        nn.init.normal_(self.mask_token, std=0.02)

    @classmethod
    def build(
        cls,
        image_size: int | Sequence[int],
        *,
        patch_size: int = 8,
        embed_dim: int = 96,
        depth: int = 4,
        num_heads: int = 3,
        mlp_ratio: float = 4.0,
        in_channels: int = 3,
        **kwargs,
    ) -> MaskedAutoencoder:
        """An MAE around a new timm ViT of these sizes (those of
        :meth:`ViTFeatureExtractor.build`, so its weights load there).

        Keyword Args:
            **kwargs: the constructor's keyword arguments (decoder sizes, ``mask_ratio``).
        """
        size = (image_size, image_size) if isinstance(image_size, int) else tuple(image_size)
        vit = VisionTransformer(
            img_size=size,
            patch_size=patch_size,
            in_chans=in_channels,
            num_classes=0,
            global_pool="",
            embed_dim=embed_dim,
            depth=depth,
            num_heads=num_heads,
            mlp_ratio=mlp_ratio,
        )
        return cls(vit, **kwargs)

    def patchify(self, pixels: torch.Tensor) -> torch.Tensor:
        """``[M, C, H, W]`` -> ``[M, N, ph * pw * C]`` (row-major patches, channels last)."""
        m, c, h, w = pixels.shape
        ph, pw = self.patch_size
        x = pixels.reshape(m, c, h // ph, ph, w // pw, pw)
        return x.permute(0, 2, 4, 3, 5, 1).reshape(m, (h // ph) * (w // pw), ph * pw * c)

    def forward(
        self, pixels: torch.Tensor, *, generator: torch.Generator | None = None
    ) -> MaskedAutoencoderOutput:
        """The MAE loss on ``pixels`` ``[M, C, H, W]`` (floats in ``[0, 1]``).

        Keyword Args:
            generator (torch.Generator, optional): for a reproducible random mask.
        """
        if pixels.ndim != 4 or tuple(pixels.shape[1:]) != (self.in_channels, *self.image_size):
            raise ValueError(
                f"pixels must be [M, {self.in_channels}, {self.image_size[0]}, "
                f"{self.image_size[1]}] floats in [0, 1], got shape {tuple(pixels.shape)}."
            )
        vit, m, n = self.vit, pixels.shape[0], self.num_patches
        keep = max(1, int(round(n * (1 - self.mask_ratio))))
        noise = torch.rand(m, n, generator=generator, device=pixels.device)
        order = noise.argsort(-1)  # the first `keep` patches stay visible
        restore = order.argsort(-1)
        visible = order[:, :keep]

        x = vit.patch_embed(pixels * 2.0 - 1.0) + vit.pos_embed[:, 1:]
        x = x.gather(1, visible.unsqueeze(-1).expand(-1, -1, x.shape[-1]))
        cls_token = (vit.cls_token + vit.pos_embed[:, :1]).expand(m, -1, -1)
        x = vit.norm(vit.blocks(vit.norm_pre(torch.cat((cls_token, x), 1))))

        y = self.decoder_embed(x)
        y_patches = torch.cat((y[:, 1:], self.mask_token.expand(m, n - keep, -1)), 1)
        y_patches = y_patches.gather(1, restore.unsqueeze(-1).expand(-1, -1, y.shape[-1]))
        y = torch.cat((y[:, :1], y_patches), 1) + self.decoder_pos_embed
        prediction = self.decoder_pred(self.decoder_norm(self.decoder_blocks(y)))[:, 1:]

        target = self.patchify(pixels)
        if self.norm_pix_loss:
            mean, var = target.mean(-1, keepdim=True), target.var(-1, keepdim=True)
            target = (target - mean) / (var + 1e-6).sqrt()
        mask = restore >= keep  # True where the patch was dropped
        per_patch = (prediction - target).square().mean(-1)
        loss = (per_patch * mask).sum() / mask.sum()
        return MaskedAutoencoderOutput(loss, prediction, mask)
