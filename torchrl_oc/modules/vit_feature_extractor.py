"""A frozen timm Vision Transformer as the feature extractor of DINOSAUR and VideoSAUR.

DINOSAUR (Seitzer et al. 2023, https://arxiv.org/abs/2209.14860) groups and reconstructs the
patch features of a frozen self-supervised ViT; VideoSAUR (Zadaianchuk et al. 2023,
https://arxiv.org/abs/2306.04829) finds the keys of the last block's attention best for its
temporal similarity loss. No weights are downloaded: they come from a local file (for example a
ViT pre-trained MAE-style on the env's own frames, or a DINO ViT that a user has, through
:meth:`ViTFeatureExtractor.from_timm`), or the ViT stays randomly initialised.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Literal

import torch
from timm.models.vision_transformer import VisionTransformer
from torch import nn

__all__ = ["ViTFeatureExtractor", "load_vit_weights"]


#: prefixes stripped from the keys of a checkpoint (DINO's training checkpoints: ``teacher`` ->
#: ``module.backbone.blocks...``)
_PREFIXES = ("module.", "backbone.")


def _read_state_dict(path: Path) -> dict:
    """The state dict in ``path`` (``torch.save`` or ``.safetensors``), unwrapped."""
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file

        payload = load_file(str(path))
    else:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    if isinstance(payload, dict):
        for key in ("state_dict", "model", "teacher"):
            if isinstance(payload.get(key), dict):
                payload = payload[key]
                break
    if not isinstance(payload, dict):
        raise ValueError(f"{path} holds no state dict (got {type(payload).__name__}).")
    out = {}
    for key, value in payload.items():
        for prefix in _PREFIXES:
            key = key.removeprefix(prefix)
        out[key] = value
    return out


def load_vit_weights(vit: nn.Module, path: str | os.PathLike, *, adapt: bool = False) -> nn.Module:
    """Load a local checkpoint of ``vit``'s weights (strictly) into it.

    Args:
        vit (nn.Module): the ViT (e.g. a timm ``VisionTransformer``).
        path (path-like): a file written by ``torch.save(vit.state_dict(), path)`` (or a
            ``.safetensors`` file), or a dict holding that state dict under ``"state_dict"``,
            ``"model"`` or ``"teacher"`` (DINO's training checkpoints); ``module.`` and
            ``backbone.`` prefixes are stripped.

    Keyword Args:
        adapt (bool): pass the weights through timm's ``checkpoint_filter_fn`` first: it
            resamples the position embedding to ``vit``'s grid (a 224-pixel checkpoint for
            64-pixel frames), converts the original DINO / DeiT layouts, and drops a
            classification head that ``vit`` does not have. Defaults to ``False`` (exact fit).

    Returns:
        nn.Module: ``vit``.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no ViT checkpoint at {path}")
    payload = _read_state_dict(path)
    if adapt:
        from timm.models.vision_transformer import checkpoint_filter_fn

        payload = checkpoint_filter_fn(payload, vit)
        if getattr(vit, "num_classes", 1) == 0:
            payload = {k: v for k, v in payload.items() if not k.startswith("head.")}
    ours = vit.state_dict()
    missing = sorted(set(ours) - set(payload))
    unexpected = sorted(set(payload) - set(ours))
    wrong = sorted(
        k for k in set(ours) & set(payload) if tuple(ours[k].shape) != tuple(payload[k].shape)
    )
    if missing or unexpected or wrong:
        raise ValueError(
            f"{path} does not fit this ViT: missing {missing[:4]}, unexpected {unexpected[:4]}, "
            f"wrong shapes {wrong[:4]}; build the extractor with the sizes the checkpoint was "
            "trained with (image_size, patch_size, embed_dim, depth, num_heads)."
        )
    vit.load_state_dict(payload)
    return vit


class ViTFeatureExtractor(nn.Module):
    """Pixels ``[*B, C, H, W]`` in ``[0, 1]`` -> patch features ``[*B, N, F]`` of a timm ViT.

    The feature extractor of DINOSAUR (Seitzer et al. 2023, https://arxiv.org/abs/2209.14860)
    and VideoSAUR (Zadaianchuk et al. 2023, https://arxiv.org/abs/2306.04829). The image is
    normalised with ``mean`` / ``std``, passed through the ViT up to ``block``, and either that
    block's output tokens (``features="tokens"``) or the keys of its self-attention
    (``features="keys"``, the heads concatenated) are returned, without the class / register
    tokens. ``N = (H / patch) * (W / patch)``, row-major (token ``n`` is patch
    ``(n // w, n % w)``, see :attr:`grid_size`). Frozen by default: eval mode, no gradients,
    ``torch.no_grad``.

    Args:
        vit (VisionTransformer): a timm ViT with a fixed image size.

    Keyword Args:
        features (str): ``"tokens"`` or ``"keys"``. Defaults to ``"tokens"``.
        block (int): index of the block to read (negative from the end). Defaults to -1.
        frozen (bool): freeze the ViT. Defaults to ``True``.
        mean, std (sequence of float): per-channel normalisation. Defaults to 0.5 (maps
            ``[0, 1]`` to ``[-1, 1]``).

    Examples:
        >>> import torch
        >>> extractor = ViTFeatureExtractor.build(32, patch_size=8, embed_dim=32, depth=2,
        ...                                       num_heads=2, features="keys")
        >>> extractor(torch.rand(5, 3, 32, 32)).shape  # [*B, N, F], N = 4 * 4
        torch.Size([5, 16, 32])
        >>> extractor.grid_size, extractor.feature_dim
        ((4, 4), 32)
    """

    def __init__(
        self,
        vit: VisionTransformer,
        *,
        features: Literal["tokens", "keys"] = "tokens",
        block: int = -1,
        frozen: bool = True,
        mean: Sequence[float] = (0.5, 0.5, 0.5),
        std: Sequence[float] = (0.5, 0.5, 0.5),
    ) -> None:
        super().__init__()
        if not isinstance(vit, VisionTransformer):
            raise TypeError(f"vit must be a timm VisionTransformer, got {type(vit).__name__}.")
        if features not in ("tokens", "keys"):
            raise ValueError(f"features must be 'tokens' or 'keys', got {features!r}.")
        depth = len(vit.blocks)
        if not isinstance(block, int) or not -depth <= block < depth:
            raise ValueError(f"block must be an int in [-{depth}, {depth}), got {block!r}.")
        in_channels = vit.patch_embed.proj.in_channels
        if len(mean) != in_channels or len(std) != in_channels:
            raise ValueError(f"mean and std need {in_channels} values (one per channel).")
        self.vit = vit
        self.features = features
        self.block = block % depth
        self.frozen = bool(frozen)
        self.in_channels = in_channels
        self.image_size: tuple[int, int] = tuple(vit.patch_embed.img_size)
        self.grid_size: tuple[int, int] = tuple(vit.patch_embed.grid_size)
        self.num_patches = self.grid_size[0] * self.grid_size[1]
        self.feature_dim: int = vit.embed_dim
        self.register_buffer("mean", torch.tensor(mean, dtype=torch.float32).view(-1, 1, 1))
        self.register_buffer("std", torch.tensor(std, dtype=torch.float32).view(-1, 1, 1))
        if self.frozen:
            vit.requires_grad_(False)
            vit.eval()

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
        features: Literal["tokens", "keys"] = "tokens",
        block: int = -1,
        checkpoint: str | os.PathLike | None = None,
        frozen: bool = True,
    ) -> ViTFeatureExtractor:
        """A timm ``VisionTransformer`` of these sizes (class token, no head), optionally loaded.

        Args:
            image_size (int or (int, int)): ``(H, W)``, multiples of ``patch_size``.

        Keyword Args:
            patch_size, embed_dim, depth, num_heads, mlp_ratio, in_channels: the ViT's sizes.
            features, block, frozen: see the class.
            checkpoint (path-like, optional): a local file of the ViT's weights
                (:func:`load_vit_weights`). Defaults to random initialisation.

        Returns:
            ViTFeatureExtractor: the extractor.
        """
        size = (image_size, image_size) if isinstance(image_size, int) else tuple(image_size)
        if len(size) != 2 or any(s % patch_size for s in size):
            raise ValueError(
                f"image_size {image_size} must be two multiples of patch_size={patch_size}."
            )
        if embed_dim % num_heads:
            raise ValueError(f"embed_dim={embed_dim} must be divisible by num_heads={num_heads}.")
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
        if checkpoint is not None:
            load_vit_weights(vit, checkpoint)
        return cls(vit, features=features, block=block, frozen=frozen)

    @classmethod
    def from_timm(
        cls,
        name: str,
        checkpoint: str | os.PathLike | None = None,
        *,
        image_size: int | Sequence[int] | None = None,
        features: Literal["tokens", "keys"] = "tokens",
        block: int = -1,
        frozen: bool = True,
        **timm_kwargs,
    ) -> ViTFeatureExtractor:
        """A named timm ViT (``pretrained=False``: nothing is downloaded), weights from a file.

        For users who have real self-supervised weights, for example DINO's ViT-S/16
        (``"vit_small_patch16_224.dino"``, Caron et al. 2021,
        https://arxiv.org/abs/2104.14294) as the timm hub stores it
        (``model.safetensors``), or the original ``dino_deitsmall16_pretrain.pth``. The
        image is normalised with the model's ``pretrained_cfg`` mean and std (ImageNet's for
        DINO). A checkpoint for another image size is adapted (the position embedding
        resampled, see :func:`load_vit_weights` with ``adapt=True``).

        Args:
            name (str): a timm model name, e.g. ``"vit_small_patch16_224.dino"``.
            checkpoint (path-like, optional): a local weight file; ``None`` keeps the random
                initialisation.

        Keyword Args:
            image_size (int or (int, int), optional): the frames' size (a multiple of the
                patch size); defaults to the model's (224).
            features, block, frozen: see the class.
            **timm_kwargs: more arguments of ``timm.create_model`` (e.g. ``depth=1`` for a
                small test model).

        Examples:
            >>> import torch
            >>> extractor = ViTFeatureExtractor.from_timm(
            ...     "vit_small_patch16_224.dino", image_size=64, depth=1)  # random weights
            >>> extractor(torch.rand(2, 3, 64, 64)).shape, extractor.grid_size
            (torch.Size([2, 16, 384]), (4, 4))

            With a file of DINO weights (not downloaded here)::

                extractor = ViTFeatureExtractor.from_timm(
                    "vit_small_patch16_224.dino", "weights/dino_vits16.safetensors",
                    image_size=224, features="keys")
                model = Dinosaur(extractor, FeatureProjection(384, 64), SlotAttention(7, 64),
                                 MLPPatchDecoder(64, 384, extractor.num_patches))
        """
        import timm

        kwargs = dict(timm_kwargs)
        if image_size is not None:
            kwargs["img_size"] = image_size
        vit = timm.create_model(name, pretrained=False, num_classes=0, global_pool="", **kwargs)
        if not isinstance(vit, VisionTransformer):
            raise TypeError(f"{name} is a timm {type(vit).__name__}, not a VisionTransformer.")
        if checkpoint is not None:
            load_vit_weights(vit, checkpoint, adapt=True)
        cfg = getattr(vit, "pretrained_cfg", None) or {}
        mean, std = cfg.get("mean", (0.5,) * 3), cfg.get("std", (0.5,) * 3)
        return cls(vit, features=features, block=block, frozen=frozen, mean=mean, std=std)

    def train(self, mode: bool = True) -> ViTFeatureExtractor:
        super().train(mode)
        if self.frozen:
            self.vit.eval()
        return self

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        """Features ``[*B, N, F]`` of ``pixels`` ``[*B, C, H, W]`` (floats in ``[0, 1]``)."""
        if pixels.ndim < 3 or tuple(pixels.shape[-3:]) != (self.in_channels, *self.image_size):
            raise ValueError(
                f"pixels must be [*B, {self.in_channels}, {self.image_size[0]}, "
                f"{self.image_size[1]}], got shape {tuple(pixels.shape)}; the ViT has a fixed "
                "image size."
            )
        if not pixels.dtype.is_floating_point:
            raise ValueError(
                f"pixels must be floats in [0, 1], got dtype {pixels.dtype}; convert uint8 images "
                "with `pixels.float() / 255`."
            )
        batch = pixels.shape[:-3]
        x = pixels.reshape(-1, *pixels.shape[-3:])
        with torch.set_grad_enabled(torch.is_grad_enabled() and not self.frozen):
            out = self._features((x - self.mean) / self.std)
        return out.reshape(*batch, *out.shape[-2:])

    def _features(self, x: torch.Tensor) -> torch.Tensor:
        vit = self.vit
        x = vit.norm_pre(vit.patch_drop(vit._pos_embed(vit.patch_embed(x))))
        for blk in vit.blocks[: self.block]:
            x = blk(x)
        blk = vit.blocks[self.block]
        if self.features == "tokens":
            x = blk(x)
        else:
            attn = blk.attn
            b, n, _ = x.shape
            qkv = attn.qkv(blk.norm1(x)).reshape(b, n, 3, attn.num_heads, attn.head_dim)
            k = attn.k_norm(qkv[:, :, 1].transpose(1, 2))  # [b, heads, n, head_dim]
            x = k.transpose(1, 2).reshape(b, n, attn.num_heads * attn.head_dim)
        return x[:, vit.num_prefix_tokens :]
