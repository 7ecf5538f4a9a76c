"""torchrl_oc.transforms."""

from torchrl_oc.transforms.slot_encoder import SlotEncoderTransform, slot_what, slot_where

__all__ = ["SlotEncoderTransform", "slot_what", "slot_where"]
