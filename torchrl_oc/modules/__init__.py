"""torchrl_oc.modules."""

from torchrl_oc.modules.cnn_encoder import CNNEncoder
from torchrl_oc.modules.goal_attention import (
    GoalConditionedAttention,
    SlotGoalActor,
    SlotGoalCritic,
    SlotGoalNetwork,
    make_slot_goal_sac_actor,
)
from torchrl_oc.modules.goal_networks import GoalConditionedMLP, RunningNormalizer
from torchrl_oc.modules.mlp_patch_decoder import MLPPatchDecoder
from torchrl_oc.modules.slot_attention import SlotAttention
from torchrl_oc.modules.slot_autoencoder import SlotAutoencoder, SlotAutoencoderOutput
from torchrl_oc.modules.slot_checkpoint import (
    SLOT_MODELS,
    load_slot_model,
    register_slot_model,
    save_slot_model,
)
from torchrl_oc.modules.soft_position_embedding import SoftPositionEmbedding, coordinate_grid
from torchrl_oc.modules.spatial_broadcast_decoder import SpatialBroadcastDecoder
from torchrl_oc.modules.transition_model import GaussianTransitionModel

__all__ = [
    "SLOT_MODELS",
    "CNNEncoder",
    "GaussianTransitionModel",
    "GoalConditionedAttention",
    "GoalConditionedMLP",
    "MLPPatchDecoder",
    "RunningNormalizer",
    "SlotAttention",
    "SlotAutoencoder",
    "SlotAutoencoderOutput",
    "SlotGoalActor",
    "SlotGoalCritic",
    "SlotGoalNetwork",
    "SoftPositionEmbedding",
    "SpatialBroadcastDecoder",
    "coordinate_grid",
    "load_slot_model",
    "make_slot_goal_sac_actor",
    "register_slot_model",
    "save_slot_model",
]
