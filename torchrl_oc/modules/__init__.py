"""torchrl_oc.modules."""

from torchrl_oc.modules.activations import SigmoidTanh, sigmoid_tanh, sigmoid_tanh_
from torchrl_oc.modules.cnn_encoder import CNNEncoder
from torchrl_oc.modules.dinosaur import Dinosaur, DinosaurOutput, FeatureProjection
from torchrl_oc.modules.goal_attention import (
    ConcatenatedSlots,
    GoalConditionedAttention,
    SlotGoalActor,
    SlotGoalCritic,
    SlotGoalNetwork,
    make_slot_goal_sac_actor,
    normal_param_extractor,
)
from torchrl_oc.modules.goal_networks import GoalConditionedMLP, RunningNormalizer
from torchrl_oc.modules.mae import MaskedAutoencoder, MaskedAutoencoderOutput
from torchrl_oc.modules.mlp_patch_decoder import MLPPatchDecoder
from torchrl_oc.modules.slot_attention import SlotAttention
from torchrl_oc.modules.slot_autoencoder import SlotAutoencoder, SlotAutoencoderOutput
from torchrl_oc.modules.slot_checkpoint import (
    SLOT_MODELS,
    load_slot_model,
    register_slot_model,
    save_slot_model,
)
from torchrl_oc.modules.slot_mixer_decoder import SlotMixerDecoder
from torchrl_oc.modules.slot_segmenter import SlotSegmenter
from torchrl_oc.modules.slot_transition_model import SlotTransitionModel
from torchrl_oc.modules.soft_position_embedding import SoftPositionEmbedding, coordinate_grid
from torchrl_oc.modules.spatial_broadcast_decoder import SpatialBroadcastDecoder
from torchrl_oc.modules.transition_model import GaussianTransitionModel
from torchrl_oc.modules.video_slot_model import VideoSlotModel, VideoSlotOutput
from torchrl_oc.modules.vit_feature_extractor import ViTFeatureExtractor, load_vit_weights

__all__ = [
    "SLOT_MODELS",
    "SigmoidTanh",
    "CNNEncoder",
    "Dinosaur",
    "DinosaurOutput",
    "FeatureProjection",
    "GaussianTransitionModel",
    "ConcatenatedSlots",
    "GoalConditionedAttention",
    "GoalConditionedMLP",
    "MLPPatchDecoder",
    "MaskedAutoencoder",
    "MaskedAutoencoderOutput",
    "RunningNormalizer",
    "SlotAttention",
    "SlotAutoencoder",
    "SlotAutoencoderOutput",
    "SlotSegmenter",
    "SlotTransitionModel",
    "SlotGoalActor",
    "SlotGoalCritic",
    "SlotGoalNetwork",
    "SlotMixerDecoder",
    "SoftPositionEmbedding",
    "SpatialBroadcastDecoder",
    "ViTFeatureExtractor",
    "VideoSlotModel",
    "VideoSlotOutput",
    "coordinate_grid",
    "load_slot_model",
    "load_vit_weights",
    "make_slot_goal_sac_actor",
    "normal_param_extractor",
    "register_slot_model",
    "save_slot_model",
    "sigmoid_tanh",
    "sigmoid_tanh_",
]
