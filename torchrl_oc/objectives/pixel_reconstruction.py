"""Pixel reconstruction loss of the Slot Attention autoencoder."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from torchrl_oc.objectives._slot_loss import _check_same_shape, _SlotModelLoss

__all__ = ["PixelReconstructionLoss"]


class PixelReconstructionLoss(_SlotModelLoss):
    """Mean squared error between a slot model's reconstruction and the input image.

    The training objective of the Slot Attention autoencoder (Locatello et al. 2020,
    https://arxiv.org/abs/2006.15055): ``mean_{C,H,W} (recon - pixels)^2`` per image, reduced over
    the batch ``[*B]`` (masks such as ``("collector", "mask")`` are honoured as in every TorchRL
    loss) and multiplied by ``weight``.

    The target may be the env's raw image: ``uint8`` pixels are divided by 255, and a
    channels-last target ``[*B, H, W, C]`` is moved channels first when the reconstruction is
    ``[*B, C, H, W]``. Float targets are used as they are (train on ``[0, 1]`` images).

    Args:
        model (TensorDictModuleBase, optional): run on (a shallow copy of) the input before the
            loss, e.g. a :class:`~tensordict.nn.TensorDictModule` around a
            :class:`~torchrl_oc.modules.SlotAutoencoder` writing ``"recon"``. Without it the loss
            reads ``recon`` from the input.

    Keyword Args:
        weight (float): factor on the loss. Defaults to 1.0.
        reduction (str): ``"mean"`` (default), ``"sum"`` or ``"none"`` over the batch.

    Returns (forward):
        TensorDict: ``loss_pixel``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl_oc.modules import SlotAutoencoder
        >>> net = SlotAutoencoder.build(32, num_slots=4, slot_dim=16, hidden=16)
        >>> model = TensorDictModule(
        ...     net, in_keys=["image"], out_keys=["recon", "masks", "slots", "attention"]
        ... )
        >>> loss_fn = PixelReconstructionLoss(model)
        >>> loss_fn.set_keys(pixels="image")
        >>> batch = TensorDict(image=torch.rand(8, 3, 32, 32), batch_size=[8])
        >>> loss = loss_fn(batch)["loss_pixel"]
        >>> loss.backward()
        >>> loss.shape
        torch.Size([])
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable tensordict keys.

        Attributes:
            pixels (NestedKey): the target image. Defaults to ``"pixels"``.
            recon (NestedKey): the model's reconstruction. Defaults to ``"recon"``.
        """

        pixels: NestedKey = "pixels"
        recon: NestedKey = "recon"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    out_keys = ["loss_pixel"]

    def _read_keys(self) -> list[NestedKey]:
        return [self.tensor_keys.pixels, self.tensor_keys.recon]

    def _per_sample(self, tensordict: TensorDictBase) -> torch.Tensor:
        recon = tensordict.get(self.tensor_keys.recon)
        target = tensordict.get(self.tensor_keys.pixels)
        if target.dtype == torch.uint8:
            target = target.float() / 255.0
        if (
            target.shape != recon.shape
            and target.ndim >= 3
            and target.movedim(-1, -3).shape == recon.shape
        ):
            target = target.movedim(-1, -3)
        _check_same_shape(
            "PixelReconstructionLoss",
            recon,
            target,
            "the target must be the image the model reconstructs ([*B, C, H, W], or channels "
            "last [*B, H, W, C]).",
        )
        error = (recon - target.to(recon.dtype).detach()).square()
        return error.flatten(-3).mean(-1)
