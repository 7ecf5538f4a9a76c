"""Tests for torchrl_oc.cai.kl: Gaussian-vs-mixture KL approximations."""

import math

import pytest
import torch
from torch.distributions import Independent, Normal, kl_divergence

from torchrl_oc.cai.kl import (
    gaussian_entropy,
    kl_to_mixture,
    pairwise_gaussian_kl,
    product_kl_to_mixture,
    variational_kl_to_mixture,
)


def _reference(loc, scale):
    """The two approximations written literally from their formulas, in float64."""
    loc, scale = loc.double(), scale.double()
    k = loc.shape[-2]
    p = [Independent(Normal(loc[..., i, :], scale[..., i, :]), 1) for i in range(k)]
    kl = torch.stack(
        [torch.stack([kl_divergence(p[i], p[j]) for j in range(k)], -1) for i in range(k)], -2
    )
    variational = math.log(k) - torch.logsumexp(-kl, -1)
    entropy = torch.stack([p[i].entropy() for i in range(k)], -1)
    var = scale.square()
    log_n = Independent(
        Normal(loc.unsqueeze(-3), (var.unsqueeze(-2) + var.unsqueeze(-3)).sqrt()), 1
    ).log_prob(loc.unsqueeze(-2))  # [..., i, k] = log N(mu_i; mu_k, s_i^2 + s_k^2)
    product = (math.log(k) - entropy - torch.logsumexp(log_n, -1)).clamp_min(0)
    return kl, variational, product


def _monte_carlo(loc, scale, n_samples, generator):
    """MC estimate of KL(p_i || 1/K sum_k p_k) for loc/scale [K, D]."""
    k = loc.shape[0]
    x = loc + scale * torch.randn(n_samples, *loc.shape, generator=generator, dtype=loc.dtype)
    log_p = Normal(loc, scale).log_prob(x).sum(-1)  # [M, i]
    log_mix = torch.logsumexp(Normal(loc, scale).log_prob(x.unsqueeze(-2)).sum(-1), -1)
    return (log_p - (log_mix - math.log(k))).mean(0)


@pytest.mark.parametrize("spread", [0.01, 1.0, 10.0])
@pytest.mark.parametrize("batch", [(), (3,), (2, 3)])
def test_matches_literal_formulas(spread, batch):
    g = torch.Generator().manual_seed(0)
    loc = torch.randn(*batch, 8, 3, generator=g) * spread
    scale = torch.rand(*batch, 8, 3, generator=g) + 0.05
    kl, variational, product = _reference(loc, scale)
    torch.testing.assert_close(pairwise_gaussian_kl(loc, scale).double(), kl, atol=1e-4, rtol=1e-5)
    torch.testing.assert_close(
        variational_kl_to_mixture(loc, scale).double(), variational, atol=2e-6, rtol=1e-5
    )
    torch.testing.assert_close(
        product_kl_to_mixture(loc, scale).double(), product, atol=2e-6, rtol=1e-5
    )
    avg = kl_to_mixture(loc, scale)
    assert avg.shape == (*batch, 8) and avg.dtype == torch.float32
    torch.testing.assert_close(avg.double(), 0.5 * (variational + product), atol=2e-6, rtol=1e-5)


def test_extreme_variances_stay_finite_and_accurate():
    # min_var 1e-8 .. max_var 200 of the reference model, far-apart and close means
    g = torch.Generator().manual_seed(1)
    loc = torch.randn(4, 16, 3, generator=g)
    scale = torch.exp(torch.empty(4, 16, 3).uniform_(math.log(1e-4), math.log(14.0), generator=g))
    _, variational, product = _reference(loc, scale)
    out = kl_to_mixture(loc, scale)
    assert torch.isfinite(out).all()
    torch.testing.assert_close(out.double(), 0.5 * (variational + product), atol=1e-5, rtol=1e-5)


def test_gradients_flow_and_match_inference_path():
    g = torch.Generator().manual_seed(2)
    loc = torch.randn(5, 8, 3, generator=g).requires_grad_()
    scale = (torch.rand(5, 8, 3, generator=g) + 0.3).requires_grad_()
    out = kl_to_mixture(loc, scale)
    out.sum().backward()
    assert loc.grad.abs().sum() > 0 and scale.grad.abs().sum() > 0
    with torch.no_grad():
        torch.testing.assert_close(kl_to_mixture(loc, scale), out.detach(), atol=1e-6, rtol=1e-5)


def test_chunking_does_not_change_the_result():
    g = torch.Generator().manual_seed(3)
    loc, scale = torch.randn(37, 16, 3, generator=g), torch.rand(37, 16, 3, generator=g) + 0.1
    full = kl_to_mixture(loc, scale)
    for chunk in (1, 5, 36, 37, 100):
        torch.testing.assert_close(kl_to_mixture(loc, scale, chunk_size=chunk), full)


@pytest.mark.parametrize("spread", [0.1, 1.0, 3.0])
def test_bracket_and_agreement_with_monte_carlo(spread):
    """product <= MC <= variational per component; the average agrees loosely.

    REFERENCE.md (K=32, D=3, scales in [0.3, 1.3]): average 0.45 vs MC 0.35 at spread 0.1,
    1.86 vs 1.54 at 1, 3.01 vs 3.01 at 3.
    """
    g = torch.Generator().manual_seed(4)
    loc = (torch.randn(32, 3, generator=g) * spread).double()
    scale = (torch.rand(32, 3, generator=g) + 0.3).double()
    mc = _monte_carlo(loc, scale, 4000, g)
    low = product_kl_to_mixture(loc, scale)
    high = variational_kl_to_mixture(loc, scale)
    avg = kl_to_mixture(loc, scale)
    tol = 0.1  # MC standard error per component is ~0.02 with 4000 samples
    assert (low <= mc + tol).all()
    assert (mc <= high + tol).all()
    assert low.mean() <= mc.mean() + 0.02 <= high.mean() + 0.04
    assert abs(avg.mean() - mc.mean()) <= 0.15 + 0.15 * mc.mean()
    if spread == 0.1:  # overlapping components: the average overestimates
        assert avg.mean() > mc.mean()


@pytest.mark.parametrize("k", [1, 2, 32])
def test_identical_components_give_exactly_zero(k):
    loc = torch.randn(4, 1, 3).expand(4, k, 3)
    scale = (torch.rand(4, 1, 3) + 0.1).expand(4, k, 3)
    for method in ("average", "variational", "product"):
        out = kl_to_mixture(loc, scale, method)
        assert out.shape == (4, k)
        assert (out == 0).all(), method


def test_far_apart_components_tend_to_log_k():
    k = 16
    loc = torch.arange(k, dtype=torch.float32)[:, None].expand(k, 3) * 1e3
    scale = torch.ones(k, 3)
    torch.testing.assert_close(variational_kl_to_mixture(loc, scale), torch.full((k,), math.log(k)))
    # the product bound keeps only its k = i term: log K - (D/2)(1 - log 2)
    expected = math.log(k) - 1.5 * (1 - math.log(2))
    torch.testing.assert_close(product_kl_to_mixture(loc, scale), torch.full((k,), expected))


def test_entropy_matches_torch_distributions():
    scale = torch.rand(6, 4) + 0.01
    expected = Independent(Normal(torch.zeros(6, 4), scale), 1).entropy()
    torch.testing.assert_close(gaussian_entropy(scale), expected)


def test_float64_stays_float64():
    loc, scale = torch.randn(3, 4, 2, dtype=torch.float64), torch.ones(3, 4, 2, dtype=torch.float64)
    assert kl_to_mixture(loc, scale).dtype == torch.float64


def test_empty_batch():
    assert kl_to_mixture(torch.zeros(0, 8, 3), torch.ones(0, 8, 3)).shape == (0, 8)


def test_bad_inputs():
    with pytest.raises(ValueError, match="same shape"):
        kl_to_mixture(torch.zeros(4, 3), torch.ones(4, 2))
    with pytest.raises(ValueError, match=r"\[\.\.\., K, D\]"):
        kl_to_mixture(torch.zeros(3), torch.ones(3))
    with pytest.raises(ValueError, match="Unknown KL approximation"):
        kl_to_mixture(torch.zeros(4, 3), torch.ones(4, 3), method="mc")
