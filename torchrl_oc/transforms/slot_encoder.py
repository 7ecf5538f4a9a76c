"""SlotEncoderTransform: a frozen slot model turning ``"pixels"`` into a ``"slots"`` sub-tensordict.

The perception stage of visual SMORL (Zadaianchuk, Seitzer & Martius, ICLR 2021,
https://arxiv.org/abs/2011.14381) on top of a slot encoder: Slot Attention (Locatello et al. 2020,
https://arxiv.org/abs/2006.15055), DINOSAUR (Seitzer et al. 2023,
https://arxiv.org/abs/2209.14860) or a recurrent video model in the style of SAVi / VideoSAUR
(Zadaianchuk et al. 2023, https://arxiv.org/abs/2306.04829). At every env step (and reset) the
image is encoded into K slots with the keys of ``DESIGN.md``:

================  ====================  ====================================================
key               shape, dtype          content
================  ====================  ====================================================
``embedding``     [*B, K, D] float32    the slot vectors
``mask``          [*B, K, h, w] float32 the model's soft masks, summing to one over K
``where``         [*B, K, 4] float32    mask centroid ``(x, y)`` and spread ``(sx, sy)`` in
                                        image coordinates (see :func:`slot_where`)
``what``          [*B, K, C] float32    mask-weighted mean colour of the input pixels,
                                        each pixel for its argmax slot (:func:`slot_what`)
``present``       [*B, K] bool          mask area (fraction of the image) >= a threshold,
                                        optionally: not spread like the background
================  ====================  ====================================================

``what`` is computed from the input image, not from the slot vector: the slot embedding also
encodes position, while the mean colour under the mask re-identifies an object wherever it moves,
which SMORL's matching reward relies on.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any, Literal

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import nn
from torchrl.data import Bounded, Categorical, Composite, TensorSpec, Unbounded
from torchrl.envs.transforms import Transform

from torchrl_oc.modules.slot_checkpoint import load_slot_model
from torchrl_oc.utils.tensordict import set_child

__all__ = ["SlotEncoderTransform", "slot_spread", "slot_what", "slot_where"]


def _cell_centres(n: int, *, device, dtype) -> torch.Tensor:
    """Centres of ``n`` equal cells spanning ``[-1, 1]``: ``(2 i + 1) / n - 1``."""
    return (torch.arange(n, device=device, dtype=dtype) * 2 + 1) / n - 1


def slot_where(masks: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """Centroid and spread of each mask, in image coordinates in ``[-1, 1]``.

    Cell ``(i, j)`` of an ``h x w`` mask covers the image region whose centre is
    ``x = (2 j + 1) / w - 1`` (columns, left to right) and ``y = (2 i + 1) / h - 1`` (rows, top to
    bottom), the convention of ``grid_sample(align_corners=False)``: ``-1`` and ``1`` are the image
    borders, whatever the mask's resolution. Each mask is normalised to a distribution over its
    cells; the centroid is its mean and the spread its standard deviation along each axis.

    Args:
        masks (torch.Tensor): ``[*B, K, h, w]`` non-negative masks.
        eps (float): added to each mask's total before normalising. Defaults to 1e-8.

    Returns:
        torch.Tensor: ``[*B, K, 4]`` = ``(x, y, sx, sy)``, clamped to ``[-1, 1]``.

    Examples:
        >>> import torch
        >>> mask = torch.zeros(1, 4, 8)
        >>> mask[0, 1, 6] = 1.0  # row 1 of 4, column 6 of 8
        >>> slot_where(mask)
        tensor([[ 0.6250, -0.2500,  0.0000,  0.0000]])
    """
    if masks.ndim < 3:
        raise ValueError(f"masks must be [*B, K, h, w], got shape {tuple(masks.shape)}.")
    h, w = masks.shape[-2:]
    ys = _cell_centres(h, device=masks.device, dtype=masks.dtype)
    xs = _cell_centres(w, device=masks.device, dtype=masks.dtype)
    mass = masks.sum((-2, -1)) + eps
    mx = masks.sum(-2)  # [*B, K, w]: marginal over rows
    my = masks.sum(-1)  # [*B, K, h]
    cx = (mx * xs).sum(-1) / mass
    cy = (my * ys).sum(-1) / mass
    vx = (mx * (xs - cx.unsqueeze(-1)).square()).sum(-1) / mass
    vy = (my * (ys - cy.unsqueeze(-1)).square()).sum(-1) / mass
    where = torch.stack((cx, cy, vx.clamp_min(0).sqrt(), vy.clamp_min(0).sqrt()), dim=-1)
    return where.clamp(-1.0, 1.0)


def slot_spread(where: torch.Tensor) -> torch.Tensor:
    """One spread per slot: the geometric mean ``sqrt(sx * sy)`` of :func:`slot_where`'s spreads.

    A uniform mask over the image has 0.577 (``background_spread`` of
    :class:`SlotEncoderTransform` thresholds it).

    Examples:
        >>> import torch
        >>> slot_spread(torch.tensor([[0.1, 0.2, 0.09, 0.04]]))
        tensor([0.0600])
    """
    return (where[..., 2] * where[..., 3]).clamp_min(0).sqrt()


def slot_what(
    masks: torch.Tensor, pixels: torch.Tensor, eps: float = 1e-8, *, hard: bool = False
) -> torch.Tensor:
    """Mask-weighted mean colour ``sum_hw mask * pixels / sum_hw mask`` of each slot.

    With ``hard=True`` each pixel counts only for the slot whose mask is largest there (weighted
    by that mask): the small mask values a slot spreads over the rest of the image no longer mix
    other objects' colours into its mean. On the committed pixel encoder this raises the
    re-identification of ``benchmarks/object_discovery.py`` (``what_reid_present``, against
    ``what_reid_present_soft_masks``). A slot that is largest nowhere depicts nothing and gets
    ``what = 0`` (giving it its soft mean instead lowered the re-identification: it then
    passes for whatever its faint mask covers).

    Args:
        masks (torch.Tensor): ``[*B, K, h, w]`` non-negative masks.
        pixels (torch.Tensor): ``[*B, C, H, W]`` float image, channels first. When ``(H, W)``
            differs from ``(h, w)`` the image is area-averaged to the mask's grid first.
        eps (float): added to each mask's total. Defaults to 1e-8.

    Keyword Args:
        hard (bool): weight each pixel for its argmax slot only (see above). Defaults to
            ``False``.

    Returns:
        torch.Tensor: ``[*B, K, C]``; in ``[0, 1]`` for pixels in ``[0, 1]``.

    Examples:
        >>> import torch
        >>> pixels = torch.zeros(3, 4, 4)
        >>> pixels[0, :2] = 1.0  # the top half is red
        >>> masks = torch.stack([pixels[0], 1 - pixels[0]])  # slot 0: top half, slot 1: bottom
        >>> slot_what(masks, pixels)
        tensor([[1., 0., 0.],
                [0., 0., 0.]])
        >>> soft = torch.stack([0.9 * pixels[0] + 0.1, 0.9 * (1 - pixels[0])])  # slot 0 bleeds
        >>> slot_what(soft, pixels)[0, 0].item() < 1, slot_what(soft, pixels, hard=True)[0, 0].item()
        (True, 1.0)
    """
    if masks.ndim < 3 or pixels.ndim != masks.ndim or pixels.shape[:-3] != masks.shape[:-3]:
        raise ValueError(
            f"masks [*B, K, h, w] and pixels [*B, C, H, W] must share *B, got shapes "
            f"{tuple(masks.shape)} and {tuple(pixels.shape)}."
        )
    batch, (h, w) = masks.shape[:-3], masks.shape[-2:]
    if tuple(pixels.shape[-2:]) != (h, w):
        c, hh, ww = pixels.shape[-3:]
        pixels = F.adaptive_avg_pool2d(pixels.reshape(-1, c, hh, ww), (h, w))
        pixels = pixels.reshape(*batch, c, h, w)
    if hard:
        # the largest mask at each pixel (an exact tie counts for each tied slot); 30x faster
        # than one_hot(argmax) here
        masks = masks * (masks == masks.amax(-3, keepdim=True))
    total = torch.einsum("...khw,...chw->...kc", masks, pixels.to(masks.dtype))
    return total / (masks.sum((-2, -1)).unsqueeze(-1) + eps)


def _as_key_list(name: str, keys) -> list[NestedKey]:
    if isinstance(keys, (str, tuple)):
        keys = [keys]
    keys = list(keys)
    if not keys or not all(isinstance(k, (str, tuple)) for k in keys):
        raise ValueError(f"{name} must be a NestedKey or a non-empty list of them, got {keys!r}.")
    return keys


class SlotEncoderTransform(Transform):
    """Encode images into a ``"slots"`` sub-tensordict with a (frozen) slot model.

    The perception stage of visual SMORL (Zadaianchuk, Seitzer & Martius, ICLR 2021,
    https://arxiv.org/abs/2011.14381) with a Slot Attention (https://arxiv.org/abs/2006.15055),
    DINOSAUR (https://arxiv.org/abs/2209.14860) or recurrent video (VideoSAUR,
    https://arxiv.org/abs/2306.04829) model. For each pair ``in_key -> out_key`` it reads an
    image ``[*B, H, W, C]`` (channels last, as envs write it) or ``[*B, C, H, W]`` and writes a
    tensordict of batch shape ``[*B, K]`` with ``embedding``, ``mask``, ``where``, ``what`` and
    ``present`` (see the module docstring, :func:`slot_where` and :func:`slot_what`). It runs at
    every step and reset of a :class:`~torchrl.envs.TransformedEnv`, and through ``forward`` on
    any tensordict (e.g. as a replay-buffer transform).

    **Pixels.** ``uint8`` images are read as ``[0, 255]`` and divided by 255; float images must
    already be in ``[0, 1]`` (a float image with values above 1 raises, since it is almost always
    an un-scaled uint8 image). The image size and channel count must be the model's
    (``model.build_kwargs["image_size"]`` and ``["in_channels"]``).

    **Initial slots.** With ``init="fixed"`` (default) the initial slots are one draw from the
    model's learned Gaussian with the generator seeded by ``seed``, shared by every image, so the
    encoding is a deterministic function of the image (and of the previous slots in recurrent
    mode). ``init="random"`` draws new initial slots at every call.

    **Recurrent mode** (``recurrent=True``): the slots of step t are initialised from the slots of
    step t-1, read from the root ``(out_key, "embedding")`` of the step's input tensordict (so
    the recurrent state lives in the data: it follows ``step_mdp``, batched envs and collectors),
    passed through ``model.predict_slots`` when the model has one (the video model's transformer
    predictor). A reset re-initialises the slots; in a batched env only the entries selected by
    the ``"_reset"`` mask are re-encoded, the others keep their slots.

    **Frozen** (default): the model is put in eval mode, its parameters get
    ``requires_grad=False``, and it runs under ``torch.no_grad``; ``transform.train()`` does not
    change that.

    A model fits when it was built by a registered ``build`` classmethod (see
    :func:`~torchrl_oc.modules.register_slot_model`), has a ``slot_attention``
    (:class:`~torchrl_oc.modules.SlotAttention`), and ``model(pixels, slots)`` (pixels
    ``[M, C, H, W]`` in ``[0, 1]``, initial slots ``[M, K, D]``) returns an output with ``.slots``
    ``[M, K, D]`` and ``.masks`` ``[M, K, h, w]``, like
    :class:`~torchrl_oc.modules.SlotAutoencoder`.

    Args:
        model (nn.Module): the slot model.

    Keyword Args:
        in_keys (NestedKey or list of NestedKey): images to encode. Defaults to ``["pixels"]``.
        out_keys (NestedKey or list of NestedKey): where to write each image's slots. Defaults to
            ``["slots"]``.
        num_slots (int, optional): K. Defaults to the model's ``slot_attention.num_slots``.
        recurrent (bool): carry the slots from step to step. Defaults to ``False``.
        init (str): ``"fixed"`` or ``"random"`` initial slots (see above). Defaults to
            ``"fixed"``.
        seed (int): seed of the fixed initial slots. Defaults to 0.
        channels_last (bool, optional): the layout of the images; ``None`` (default) detects it
            from the shape (``[..., H, W, C]`` or ``[..., C, H, W]``) and raises if both fit.
        mask_source (str): ``"decoder"`` (default): the decoder's alpha masks;
            ``"attention"``: Slot Attention's last attention on the feature map, which skips
            the decoder when the model has a ``group(pixels, slots) -> (slots, attention)``
            method or, like :class:`~torchrl_oc.modules.SlotAutoencoder`, an ``encoder`` with
            ``output_size`` (much faster: the decoder dominates the cost of a pixel model), and
            otherwise reads ``.attention`` of the model's output.
        what_masks (str): ``"hard"`` (default): ``what`` weights each pixel for the slot whose
            mask is largest there (``slot_what(..., hard=True)``); ``"soft"``: by every slot's
            soft mask (lower re-identification: a slot's small mask values elsewhere mix in
            other objects' colours; see :func:`slot_what`).
        present_threshold (float): a slot is ``present`` when its mask covers at least this
            fraction of the image (see ``present_masks``). Defaults to 0.002 (8 pixels of 64x64;
            a 0.035 m puck of ``MultiObjectRearrange`` covers 0.007).
        present_masks (str): how a slot's area is measured for ``present_threshold``:
            ``"soft"`` (default): the mean of its soft mask; ``"hard"``: the fraction of pixels
            where its mask is the largest. With ``"soft"``, a slot that is largest nowhere (it
            depicts nothing, and gets ``what = 0``) still counts as present when its faint mask
            adds up to the threshold; ``"hard"`` does not count it.
        background_spread (float, optional): a slot whose mask is spread like the background
            (the geometric mean of the spreads ``sqrt(sx * sy)`` of ``where`` above this) is not
            present. SMORL's goals and sub-goals are objects, and the goal sampler and the
            sub-goal composer take every present slot; a uniform mask over the image has spread
            ``1 / sqrt(3)`` (0.577), an object's mask far less. ``None`` (default) keeps every
            slot. ``torchrl_oc.smorl.SLOT_PRESENCE["objects"]`` uses 0.4
            (``benchmarks/slot_presence.py`` measures the spreads of an encoder's slots).
        frozen (bool): freeze the model (see above). Defaults to ``True``.
        check_range (bool): check that float pixels lie in ``[0, 1]`` (one device sync per
            call). Defaults to ``True``.
        reuse_unchanged (bool): at an env step, an image equal to the previous step's keeps
            its slots instead of being encoded again, e.g. the constant ``"goal_pixels"`` of
            ``MultiObjectRearrange`` (half the encoding cost with a goal image). Defaults to
            ``False``.
        compile (bool): run the model's grouping under ``torch.compile`` (fixed shapes: one
            compilation per batch shape, a minute or more on a CPU core the first time a shape
            is seen); it lowers the latency of one frame (``benchmarks/object_discovery.py``
            times both). The compiled function is not pickled: a copy of the transform
            compiles again. Defaults to ``False``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_oc.modules import SlotAutoencoder
        >>> model = SlotAutoencoder.build(32, num_slots=4, slot_dim=16, hidden=16)
        >>> transform = SlotEncoderTransform(model)
        >>> td = TensorDict(pixels=torch.randint(0, 256, (5, 32, 32, 3), dtype=torch.uint8),
        ...                 batch_size=[5])
        >>> slots = transform(td)["slots"]
        >>> slots.batch_size, slots["embedding"].shape, slots["mask"].shape
        (torch.Size([5, 4]), torch.Size([5, 4, 16]), torch.Size([5, 4, 32, 32]))
        >>> slots["where"].shape, slots["what"].shape, slots["present"].dtype
        (torch.Size([5, 4, 4]), torch.Size([5, 4, 3]), torch.bool)
        >>> bool(torch.allclose(slots["mask"].sum(1), torch.ones(5, 32, 32)))
        True

        On an env, with the recurrent state reset with each episode:

        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl_oc.envs import make_env
        >>> env = TransformedEnv(make_env("MultiObjectRearrange", n_objects=2, from_pixels=True,
        ...                               image_size=32), SlotEncoderTransform(model, recurrent=True))
        >>> env.rollout(3)["next", "slots", "where"].shape
        torch.Size([3, 4, 4])
        >>> env.close()
    """

    def __init__(
        self,
        model: nn.Module,
        *,
        in_keys: NestedKey | Sequence[NestedKey] = "pixels",
        out_keys: NestedKey | Sequence[NestedKey] = "slots",
        num_slots: int | None = None,
        recurrent: bool = False,
        init: Literal["fixed", "random"] = "fixed",
        seed: int = 0,
        channels_last: bool | None = None,
        mask_source: Literal["decoder", "attention"] = "decoder",
        what_masks: Literal["hard", "soft"] = "hard",
        present_threshold: float = 0.002,
        present_masks: Literal["soft", "hard"] = "soft",
        background_spread: float | None = None,
        frozen: bool = True,
        check_range: bool = True,
        reuse_unchanged: bool = False,
        compile: bool = False,
    ) -> None:
        in_keys = _as_key_list("in_keys", in_keys)
        out_keys = _as_key_list("out_keys", out_keys)
        if len(in_keys) != len(out_keys):
            raise ValueError(
                f"in_keys {in_keys} and out_keys {out_keys} must have the same length: one slot "
                "tensordict per image."
            )
        super().__init__(in_keys=in_keys, out_keys=out_keys)
        if not isinstance(model, nn.Module):
            raise TypeError(f"model must be an nn.Module slot model, got {type(model)}.")
        name = type(model).__name__
        build_kwargs = getattr(model, "build_kwargs", None)
        if not isinstance(build_kwargs, dict) or "image_size" not in build_kwargs:
            raise TypeError(
                f"{name} has no build_kwargs with an image_size: build the model with its "
                "build(...) classmethod (e.g. SlotAutoencoder.build) or load it with "
                "SlotEncoderTransform.from_checkpoint."
            )
        slot_attention = getattr(model, "slot_attention", None)
        if not callable(getattr(slot_attention, "sample_slots", None)):
            raise TypeError(
                f"{name} has no slot_attention with sample_slots: it is not a slot model this "
                "transform can drive (SlotAutoencoder, Dinosaur, the video model)."
            )
        if init not in ("fixed", "random"):
            raise ValueError(f"init must be 'fixed' or 'random', got {init!r}.")
        if mask_source not in ("decoder", "attention"):
            raise ValueError(f"mask_source must be 'decoder' or 'attention', got {mask_source!r}.")
        if what_masks not in ("hard", "soft"):
            raise ValueError(f"what_masks must be 'hard' or 'soft', got {what_masks!r}.")
        if channels_last not in (None, True, False):
            raise ValueError(f"channels_last must be None, True or False, got {channels_last!r}.")
        if not (isinstance(present_threshold, (int, float)) and 0 <= present_threshold <= 1):
            raise ValueError(
                f"present_threshold is a fraction of the image in [0, 1], got {present_threshold!r}."
            )
        if present_masks not in ("hard", "soft"):
            raise ValueError(f"present_masks must be 'hard' or 'soft', got {present_masks!r}.")
        if background_spread is not None and not (
            isinstance(background_spread, (int, float))
            and not isinstance(background_spread, bool)
            and background_spread > 0
        ):
            raise ValueError(
                "background_spread is a spread in image coordinates > 0 (a uniform mask has "
                f"0.577), or None to keep every slot; got {background_spread!r}."
            )
        size = build_kwargs["image_size"]
        self.image_size: tuple[int, int] = (size, size) if isinstance(size, int) else tuple(size)
        self.in_channels: int = int(build_kwargs.get("in_channels", 3))
        self.num_slots: int = slot_attention.num_slots if num_slots is None else int(num_slots)
        if self.num_slots < 1:
            raise ValueError(f"num_slots must be a positive int, got {num_slots!r}.")
        self.model = model
        self.recurrent = bool(recurrent)
        self.init = init
        self.seed = int(seed)
        self.channels_last = channels_last
        self.mask_source = mask_source
        self.what_masks = what_masks
        self.present_threshold = float(present_threshold)
        self.present_masks = present_masks
        self.background_spread = None if background_spread is None else float(background_spread)
        self.frozen = bool(frozen)
        self.check_range = bool(check_range)
        self.reuse_unchanged = bool(reuse_unchanged)
        self.compile = bool(compile)
        self._compiled_group = None
        self.checkpoint_metadata: dict[str, Any] | None = None
        if self.frozen:
            model.requires_grad_(False)
            model.eval()
        # one probe pass gives the slot size and the mask grid (for the specs)
        with torch.no_grad():
            param = next(model.parameters())
            probe = torch.zeros(
                1, self.in_channels, *self.image_size, device=param.device, dtype=param.dtype
            )
            slots, masks = self._group_eager(probe, self._initial_slots(1))
        if not (isinstance(masks, torch.Tensor) and isinstance(slots, torch.Tensor)):
            what = ".attention" if mask_source == "attention" else ".masks"
            raise TypeError(
                f"{name}(pixels, slots) must return an output with {what} and .slots tensors."
            )
        if masks.ndim != 4 or masks.shape[:2] != (1, self.num_slots) or slots.ndim != 3:
            raise TypeError(
                f"{name} returned masks {tuple(masks.shape)} and slots {tuple(slots.shape)}; "
                f"expected [M, K, h, w] and [M, K, D] with K = {self.num_slots}."
            )
        self.slot_dim: int = slots.shape[-1]
        self.mask_size: tuple[int, int] = tuple(masks.shape[-2:])

    # -- construction from a file ---------------------------------------------------------
    @classmethod
    def from_checkpoint(
        cls,
        path: str | os.PathLike,
        *,
        architecture: str | type | None = None,
        map_location: str | torch.device = "cpu",
        **kwargs,
    ) -> SlotEncoderTransform:
        """The transform around the model saved by :func:`~torchrl_oc.modules.save_slot_model`.

        Args:
            path (path-like): the checkpoint file.

        Keyword Args:
            architecture (str or type, optional): the model class (or its name) the file must
                hold; another one raises ``ValueError``.
            map_location: where to load the weights. Defaults to ``"cpu"``.
            **kwargs: the constructor's keyword arguments.

        Returns:
            SlotEncoderTransform: with the checkpoint's metadata in ``checkpoint_metadata``.
        """
        model, meta = load_slot_model(path, map_location=map_location)
        if architecture is not None:
            expected = architecture if isinstance(architecture, str) else architecture.__name__
            if meta["model"] != expected:
                raise ValueError(
                    f"{path} holds a {meta['model']} but architecture={expected!r} was asked for; "
                    "pass the checkpoint of that model or drop architecture=."
                )
        transform = cls(model, **kwargs)
        transform.checkpoint_metadata = meta
        return transform

    def train(self, mode: bool = True) -> SlotEncoderTransform:
        super().train(mode)
        if self.frozen:
            self.model.eval()
        return self

    # -- encoding -------------------------------------------------------------------------
    def _initial_slots(self, m: int) -> torch.Tensor:
        sa = self.model.slot_attention
        if self.init == "fixed":
            param = next(sa.parameters())
            g = torch.Generator(device=param.device).manual_seed(self.seed)
            slots = sa.sample_slots((), self.num_slots, generator=g)
            return slots.expand(m, *slots.shape)
        return sa.sample_slots((m,), self.num_slots)

    def _group(self, x: torch.Tensor, init: torch.Tensor):
        """``(slots, masks)`` of ``x`` ``[M, C, H, W]`` from the initial slots ``init``."""
        if not self.compile:
            return self._group_eager(x, init)
        if self._compiled_group is None:
            self._compiled_group = torch.compile(self._group_eager, dynamic=False)
        return self._compiled_group(x, init)

    def __getstate__(self):
        state = super().__getstate__()
        state["_compiled_group"] = None  # compiled code does not pickle; copies compile again
        return state

    def _group_eager(self, x: torch.Tensor, init: torch.Tensor):
        if self.mask_source == "attention":
            group = getattr(self.model, "group", None)
            if callable(group):
                return group(x, init)
            encoder = getattr(self.model, "encoder", None)
            if callable(getattr(encoder, "output_size", None)):  # SlotAutoencoder: CNN tokens
                slots, attention = self.model.slot_attention(encoder(x), init)
                grid = encoder.output_size(*x.shape[-2:])
                return slots, attention.reshape(*attention.shape[:-1], *grid)
            out = self.model(x, init)
            return getattr(out, "slots", None), getattr(out, "attention", None)
        out = self.model(x, init)
        return getattr(out, "slots", None), getattr(out, "masks", None)

    def _to_float_chw(self, key: NestedKey, pixels: torch.Tensor) -> torch.Tensor:
        """``[*B, H, W, C]`` or ``[*B, C, H, W]`` pixels -> ``[*B, C, H, W]`` floats in [0, 1]."""
        (h, w), c = self.image_size, self.in_channels
        shape = tuple(pixels.shape)
        last = pixels.ndim >= 3 and shape[-3:] == (h, w, c)
        first = pixels.ndim >= 3 and shape[-3:] == (c, h, w)
        layout = self.channels_last
        if layout is None:
            if last and first:
                raise ValueError(
                    f"{key}: shape {shape} fits both [..., H, W, C] and [..., C, H, W]; pass "
                    "channels_last=True or False."
                )
            if not (last or first):
                raise ValueError(
                    f"{key}: expected images [*B, {h}, {w}, {c}] (channels last) or "
                    f"[*B, {c}, {h}, {w}] (channels first), got shape {shape}. The model was built "
                    f"for {h}x{w} images with {c} channels: resize them (torchrl's Resize) or use "
                    "a model built for this size."
                )
            layout = last
        elif (layout and not last) or (not layout and not first):
            want = f"[*B, {h}, {w}, {c}]" if layout else f"[*B, {c}, {h}, {w}]"
            raise ValueError(
                f"{key}: expected {want} (channels_last={layout}), got shape {shape}. The model "
                f"was built for {h}x{w} images with {c} channels."
            )
        if pixels.dtype == torch.uint8:
            x = pixels.float() / 255.0
        elif pixels.dtype.is_floating_point:
            x = pixels.float()
            if self.check_range and x.numel():
                lo, hi = x.min().item(), x.max().item()
                if hi > 1.0 + 1e-5 or lo < -1e-5:
                    raise ValueError(
                        f"{key}: float pixels must be in [0, 1], got values in [{lo:.3g}, "
                        f"{hi:.3g}]. Pass uint8 images in [0, 255] as they are, or divide float "
                        "images by 255 (torchrl's ToTensorImage does)."
                    )
        else:
            raise TypeError(
                f"{key}: pixels must be uint8 in [0, 255] or float in [0, 1], got dtype "
                f"{pixels.dtype}."
            )
        if layout:
            x = x.movedim(-1, -3)
        return x

    def encode(self, pixels: torch.Tensor, slots: torch.Tensor | None = None) -> TensorDictBase:
        """Encode ``pixels`` into a slot tensordict.

        Args:
            pixels (torch.Tensor): ``[*B, H, W, C]`` or ``[*B, C, H, W]``, uint8 or float in
                ``[0, 1]``.
            slots (torch.Tensor, optional): previous slots ``[*B, K', D]`` to initialise from
                (through ``model.predict_slots`` when the model has it). Defaults to the
                initial slots of ``init``.

        Returns:
            TensorDict: batch shape ``[*B, K]``, keys ``embedding``, ``mask``, ``where``,
            ``what``, ``present``; on the device of ``pixels`` (the model runs on its own).
        """
        return self._encode(self.in_keys[0], pixels, slots)

    def _encode(
        self, key: NestedKey, pixels: torch.Tensor, prev: torch.Tensor | None = None
    ) -> TensorDictBase:
        param = next(self.model.parameters())
        x = self._to_float_chw(key, pixels).to(param.device)
        batch, c = x.shape[:-3], self.in_channels
        x = x.reshape(-1, c, *self.image_size)
        m = x.shape[0]
        with torch.set_grad_enabled(torch.is_grad_enabled() and not self.frozen):
            if prev is None:
                init = self._initial_slots(m)
            else:
                init = prev.to(param.device).reshape(m, prev.shape[-2], prev.shape[-1])
                predict = getattr(self.model, "predict_slots", None)
                if predict is not None:
                    init = predict(init)
            slots, masks = self._group(x, init)
            slots, masks = slots.float(), masks.float()
            k = slots.shape[-2]
            where = slot_where(masks)
            present = self._present(masks, where)
            td = TensorDict(
                {
                    "embedding": slots.reshape(*batch, k, slots.shape[-1]),
                    "mask": masks.reshape(*batch, k, *masks.shape[-2:]),
                    "where": where.reshape(*batch, k, 4),
                    "what": slot_what(masks, x, hard=self.what_masks == "hard")
                    .clamp(0.0, 1.0)
                    .reshape(*batch, k, c),
                    "present": present.reshape(*batch, k),
                },
                batch_size=[*batch, k],
            )
        # the slots follow the images (an env on the CPU with the model on a GPU gets CPU slots)
        return td if pixels.device == param.device else td.to(pixels.device)

    def _present(self, masks: torch.Tensor, where: torch.Tensor) -> torch.Tensor:
        """``[M, K]`` bool from the masks ``[M, K, h, w]`` and ``where`` ``[M, K, 4]``."""
        if self.present_masks == "hard":
            area = (masks == masks.amax(-3, keepdim=True)).float().mean((-2, -1))
        else:
            area = masks.mean((-2, -1))
        present = area >= self.present_threshold
        if self.background_spread is not None:
            present = present & (slot_spread(where) <= self.background_spread)
        return present

    # -- tensordict plumbing --------------------------------------------------------------
    def _get_pixels(self, tensordict: TensorDictBase, key: NestedKey) -> torch.Tensor | None:
        pixels = tensordict.get(key, None)
        if pixels is None and not self.missing_tolerance:
            raise KeyError(f"{type(self).__name__}: {key!r} not found in {tensordict}")
        return pixels

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        for in_key, out_key in zip(self.in_keys, self.out_keys):
            pixels = self._get_pixels(next_tensordict, in_key)
            if pixels is not None:
                set_child(next_tensordict, out_key, self._encode(in_key, pixels))
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Encode every image of ``tensordict`` with fresh initial slots (no recurrence)."""
        return self._call(tensordict)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        for in_key, out_key in zip(self.in_keys, self.out_keys):
            pixels = self._get_pixels(next_tensordict, in_key)
            if pixels is None:
                continue
            prev = None
            if self.recurrent:
                prev = tensordict.get((*_key_tuple(out_key), "embedding"), None)
            if self.reuse_unchanged:
                old_pixels = tensordict.get(in_key, None)
                old_slots = tensordict.get(out_key, None)
                if (
                    old_pixels is not None
                    and old_slots is not None
                    and old_pixels.shape == pixels.shape
                ):
                    batch = pixels.shape[:-3]
                    same = (old_pixels == pixels).reshape(*batch, -1).all(-1)
                    if bool(same.all()):
                        set_child(next_tensordict, out_key, old_slots.clone())
                        continue
                    if bool(same.any()):  # re-encode the changed images only
                        slots = old_slots.clone()
                        changed = ~same
                        sub_prev = None if prev is None else prev[changed]
                        slots[changed] = self._encode(in_key, pixels[changed], sub_prev).to(
                            slots.device
                        )
                        set_child(next_tensordict, out_key, slots)
                        continue
            set_child(next_tensordict, out_key, self._encode(in_key, pixels, prev))
        return next_tensordict

    def _reset_mask(self, tensordict: TensorDictBase | None, batch: torch.Size):
        if tensordict is None:
            return None
        parent = self.parent
        keys = parent.reset_keys if parent is not None else ["_reset"]
        reset = tensordict.get(keys[0], None) if keys else None
        if reset is None:
            return None
        return reset.reshape(*batch, -1).any(-1)

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        for in_key, out_key in zip(self.in_keys, self.out_keys):
            pixels = self._get_pixels(tensordict_reset, in_key)
            if pixels is None:
                continue
            batch = pixels.shape[:-3]
            reset = self._reset_mask(tensordict, batch)
            prev = tensordict.get(out_key, None) if tensordict is not None else None
            if reset is None or prev is None or bool(reset.all()) or not batch:
                set_child(tensordict_reset, out_key, self._encode(in_key, pixels))
                continue
            # partial reset of a batched env: re-encode the reset entries only
            slots = prev.clone()
            if reset.any():
                reset = reset.to(pixels.device)
                slots[reset.to(slots.device)] = self._encode(in_key, pixels[reset]).to(slots.device)
            set_child(tensordict_reset, out_key, slots)
        return tensordict_reset

    # -- specs ----------------------------------------------------------------------------
    def transform_observation_spec(self, observation_spec: TensorSpec) -> TensorSpec:
        (h, w), c, k = self.image_size, self.in_channels, self.num_slots
        for in_key, out_key in zip(self.in_keys, self.out_keys):
            try:
                spec = observation_spec[in_key]
            except KeyError:
                if self.missing_tolerance:
                    continue
                raise KeyError(
                    f"{type(self).__name__}: {in_key!r} is not in the observation spec; build "
                    "the env with pixels (e.g. from_pixels=True) or set in_keys."
                ) from None
            shape = tuple(spec.shape)
            if self.channels_last is None:
                is_last = shape[-3:] == (h, w, c) and shape[-3:] != (c, h, w)
                ok = shape[-3:] in ((h, w, c), (c, h, w))
            else:
                is_last = self.channels_last
                ok = shape[-3:] == ((h, w, c) if is_last else (c, h, w))
            if len(shape) < 3 or not ok:
                raise ValueError(
                    f"{in_key!r} has spec shape {shape}, but the slot model needs {h}x{w} images "
                    f"with {c} channels ([*B, {h}, {w}, {c}] or [*B, {c}, {h}, {w}]); resize "
                    "them (torchrl's Resize) or use a model built for this size."
                )
            if spec.dtype != torch.uint8 and not spec.dtype.is_floating_point:
                raise TypeError(
                    f"{in_key!r} has dtype {spec.dtype}; the slot encoder reads uint8 in [0, 255] "
                    "or float in [0, 1]."
                )
            batch, device = shape[:-3], spec.device
            observation_spec[out_key] = Composite(
                embedding=Unbounded((*batch, k, self.slot_dim), device=device),
                mask=Bounded(0.0, 1.0, (*batch, k, *self.mask_size), device=device),
                where=Bounded(-1.0, 1.0, (*batch, k, 4), device=device),
                what=Bounded(0.0, 1.0, (*batch, k, c), device=device),
                present=Categorical(2, (*batch, k), dtype=torch.bool, device=device),
                shape=(*batch, k),
                device=device,
            )
        return observation_spec

    def extra_repr(self) -> str:
        return (
            f"model={type(self.model).__name__}, num_slots={self.num_slots}, "
            f"recurrent={self.recurrent}, init={self.init!r}, mask_source={self.mask_source!r}, "
            f"frozen={self.frozen}"
        )


def _key_tuple(key: NestedKey) -> tuple[str, ...]:
    return (key,) if isinstance(key, str) else tuple(key)
