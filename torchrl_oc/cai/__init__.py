"""torchrl_oc.cai."""

from torchrl_oc.cai.bonus import CAIRewardBonus
from torchrl_oc.cai.diagnostics import CALL_COLUMNS, CAICallDiagnostics, load_or_make_held_out
from torchrl_oc.cai.exploration import CausalActionExploration
from torchrl_oc.cai.kl import (
    gaussian_entropy,
    kl_to_mixture,
    pairwise_gaussian_kl,
    product_kl_to_mixture,
    variational_kl_to_mixture,
)
from torchrl_oc.cai.sampler import CAIPrioritizedSampler
from torchrl_oc.cai.schedule import RELEASE_MULTIPLIERS, CAISchedule
from torchrl_oc.cai.scorer import CAIScorer
from torchrl_oc.cai.trainer import CAITrainer, NonFiniteError
from torchrl_oc.cai.training import fit_transition_model

__all__ = [
    "CALL_COLUMNS",
    "CAICallDiagnostics",
    "CAIPrioritizedSampler",
    "CAIRewardBonus",
    "CAISchedule",
    "CAIScorer",
    "CAITrainer",
    "CausalActionExploration",
    "NonFiniteError",
    "RELEASE_MULTIPLIERS",
    "fit_transition_model",
    "gaussian_entropy",
    "kl_to_mixture",
    "load_or_make_held_out",
    "pairwise_gaussian_kl",
    "product_kl_to_mixture",
    "variational_kl_to_mixture",
]

from torchrl_oc.cai import ddpg_her  # noqa: E402  (DDPG + HER with CAI: Config, Agent, ...)

__all__ += ["ddpg_her"]
