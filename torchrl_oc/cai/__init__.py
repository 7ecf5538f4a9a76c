"""torchrl_oc.cai."""

from torchrl_oc.cai.kl import (
    gaussian_entropy,
    kl_to_mixture,
    pairwise_gaussian_kl,
    product_kl_to_mixture,
    variational_kl_to_mixture,
)
from torchrl_oc.cai.scorer import CAIScorer

__all__ = [
    "CAIScorer",
    "gaussian_entropy",
    "kl_to_mixture",
    "pairwise_gaussian_kl",
    "product_kl_to_mixture",
    "variational_kl_to_mixture",
]
