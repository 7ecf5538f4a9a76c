"""torchrl_oc.transforms."""

from torchrl_oc.transforms.ground_truth_slots import GroundTruthSlots
from torchrl_oc.transforms.slot_encoder import (
    SlotEncoderTransform,
    slot_spread,
    slot_what,
    slot_where,
)
from torchrl_oc.transforms.slot_entities import SlotEntities, entity_observation
from torchrl_oc.transforms.slot_permanence import SlotPermanence

__all__ = [
    "GroundTruthSlots",
    "SlotEncoderTransform",
    "SlotEntities",
    "entity_observation",
    "SlotPermanence",
    "slot_spread",
    "slot_what",
    "slot_where",
]
