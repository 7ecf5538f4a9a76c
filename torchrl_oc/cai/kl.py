"""KL divergence between a diagonal Gaussian and a uniform mixture of diagonal Gaussians.

The causal action influence estimator (Seitzer, Schölkopf & Martius 2021, eq. 4,
https://arxiv.org/abs/2106.03443) needs, for each of K candidate actions, the divergence
``KL(p_i || 1/K sum_k p_k)`` between the transition distribution ``p_i = N(mu_i, diag sigma_i^2)``
under action ``a_i`` and the uniform mixture over all K candidates. This has no closed form; we
use the two approximations of Durrieu, Thiran & Kelly (2012, "Lower and upper bounds for
approximation of the Kullback-Leibler divergence between Gaussian mixture models", ICASSP),
specialised to a single Gaussian against a mixture:

- variational (an upper bound): ``log K - logsumexp_k(-KL(p_i || p_k))``
- product (a lower bound, from Jensen's inequality on the cross-entropy):
  ``max(0, log K - H(p_i) - logsumexp_k log N(mu_i; mu_k, sigma_i^2 + sigma_k^2))``

and their average, as the CAI reference implementation does.

All functions are vectorised over any leading batch shape and over the K components
(pairwise ``[..., K, K]`` terms) and accumulate in float32 (float64 inputs stay float64).
"""

from __future__ import annotations

import math
from typing import Literal

import torch

__all__ = [
    "gaussian_entropy",
    "pairwise_gaussian_kl",
    "kl_to_mixture",
    "variational_kl_to_mixture",
    "product_kl_to_mixture",
]

_HALF_LOG_2PI_E = 0.5 * math.log(2.0 * math.pi * math.e)


def _check_loc_scale(loc: torch.Tensor, scale: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    if loc.shape != scale.shape:
        raise ValueError(
            f"loc and scale must have the same shape [..., K, D], got {tuple(loc.shape)} and "
            f"{tuple(scale.shape)}. Pass one scale (standard deviation) per mean entry."
        )
    if loc.ndim < 2:
        raise ValueError(
            f"loc and scale must have shape [..., K, D] (K components of dimension D), got "
            f"{tuple(loc.shape)}. Add the component dimension, e.g. loc.unsqueeze(-2)."
        )
    dtype = torch.promote_types(loc.dtype, torch.float32)
    return loc.to(dtype), scale.to(dtype)


def gaussian_entropy(scale: torch.Tensor) -> torch.Tensor:
    """Differential entropy of a diagonal Gaussian, in nats.

    ``H = sum_d (0.5 log(2 pi e) + log sigma_d)``.

    Args:
        scale (torch.Tensor): standard deviations, shape ``[..., D]``.

    Returns:
        torch.Tensor: entropies of shape ``[...]`` (float32 or wider).

    Examples:
        >>> import torch
        >>> h = gaussian_entropy(torch.ones(2, 3))
        >>> torch.allclose(h, torch.full((2,), 1.5 * (1 + torch.log(torch.tensor(2 * torch.pi)))))
        True
    """
    scale = scale.to(torch.promote_types(scale.dtype, torch.float32))
    return (scale.log() + _HALF_LOG_2PI_E).sum(-1)


def pairwise_gaussian_kl(loc: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """All pairwise KL divergences ``KL(p_i || p_k)`` between K diagonal Gaussians.

    Args:
        loc (torch.Tensor): means, shape ``[..., K, D]``.
        scale (torch.Tensor): standard deviations, shape ``[..., K, D]``.

    Returns:
        torch.Tensor: ``[..., K, K]`` tensor whose entry ``[..., i, k]`` is ``KL(p_i || p_k)``;
        the diagonal is exactly zero.

    Examples:
        >>> import torch
        >>> loc = torch.tensor([[0.0], [1.0]])
        >>> scale = torch.ones(2, 1)
        >>> pairwise_gaussian_kl(loc, scale)
        tensor([[0.0000, 0.5000],
                [0.5000, 0.0000]])
    """
    loc, scale = _check_loc_scale(loc, scale)
    log_scale = scale.log()
    var = scale.square()
    inv_var = var.reciprocal()
    # sum_d (log sigma_k - log sigma_i): a [K] vector difference, exactly 0 on the diagonal.
    log_det = log_scale.sum(-1)
    log_ratio = log_det.unsqueeze(-2) - log_det.unsqueeze(-1)
    # sum_d (sigma_i^2 + (mu_i - mu_k)^2) / sigma_k^2 - D, elementwise (no cancellation).
    diff = loc.unsqueeze(-2) - loc.unsqueeze(-3)  # [..., i, k, D]
    quad = ((var.unsqueeze(-2) + diff.square()) * inv_var.unsqueeze(-3)).sum(-1)
    return log_ratio + 0.5 * (quad - loc.shape[-1])


def _mixture_kl_terms(
    loc: torch.Tensor, scale: torch.Tensor, variational: bool, product: bool
) -> tuple[torch.Tensor | None, torch.Tensor | None]:
    """Both approximations for ``loc``/``scale`` of shape ``[N, K, D]``, fused.

    Works dimension by dimension on ``[N, K, K]`` slabs (no reduction over a tiny trailing dim),
    in place, with ``sum_d v_i / v_k`` as one batched matmul, and needs no per-pair logarithm:

    - ``exp(-KL_ik) = exp(ld_i - ld_k + D/2 - 1/2 sum_d (v_i + (m_i - m_k)^2) / v_k)`` with
      ``ld = sum_d log sigma_d``; the ``k = i`` term is exactly 1, so the mean over k lies in
      ``[1/K, 1]`` and its log is safe (and exactly 0 when all components coincide).
    - ``exp(-g_ik) = e^{D/2} prod_d (1 + v_k / v_i)^{-1/2} exp(-1/2 sum_d (m_i - m_k)^2 / (v_i + v_k))``;
      the ``k = i`` term is ``e^{D/2} 2^{-D/2} > 1`` so the mean never underflows, and an overflow
      of the ratio product only sends a negligible term to 0.
    """
    d_dim = loc.shape[-1]
    var = scale.square()
    inv_var = var.reciprocal()
    mu_t, var_t, inv_t = loc.movedim(-1, 0), var.movedim(-1, 0), inv_var.movedim(-1, 0)
    # sum_d v_i / v_k for all pairs: one batched matmul of positive terms (no cancellation)
    acc_kl = torch.matmul(var, inv_var.transpose(-1, -2)) if variational else None
    acc_q = ratio = None
    for d in range(d_dim):
        m, v, iv = mu_t[d], var_t[d], inv_t[d]
        diff2 = (m.unsqueeze(-1) - m.unsqueeze(-2)).square_()  # [N, i, k]
        if variational:
            acc_kl.addcmul_(diff2, iv.unsqueeze(-2))
        if product:
            v_sum = v.unsqueeze(-1) + v.unsqueeze(-2)
            acc_q = diff2.div_(v_sum) if acc_q is None else acc_q.addcdiv_(diff2, v_sum)
            r = v_sum.mul_(iv.unsqueeze(-1))
            ratio = r if ratio is None else ratio.mul_(r)
    out_var = out_prod = None
    if variational:
        log_det = scale.log().sum(-1)
        shift = (log_det.unsqueeze(-1) - log_det.unsqueeze(-2)).add_(0.5 * d_dim)
        out_var = acc_kl.mul_(-0.5).add_(shift).exp_().mean(-1).log_().neg_()
    if product:
        e_g = acc_q.mul_(-0.5).exp_().mul_(ratio.rsqrt_())
        out_prod = e_g.mean(-1).log_().add_(0.5 * d_dim).neg_().clamp_min_(0.0)
    return out_var, out_prod


def _mixture_kl_terms_autograd(
    loc: torch.Tensor, scale: torch.Tensor, variational: bool, product: bool
) -> tuple[torch.Tensor | None, torch.Tensor | None]:
    """The same quantities as :func:`_mixture_kl_terms`, out of place (differentiable)."""
    k, d_dim = loc.shape[-2:]
    out_var = out_prod = None
    if variational:
        kl = pairwise_gaussian_kl(loc, scale)
        out_var = math.log(k) - torch.logsumexp(-kl, dim=-1)
    if product:
        var = scale.square()
        var_i = var.unsqueeze(-2)
        var_sum = var_i + var.unsqueeze(-3)
        diff2 = (loc.unsqueeze(-2) - loc.unsqueeze(-3)).square()
        g = 0.5 * (torch.log(var_sum / var_i) - 1.0 + diff2 / var_sum).sum(-1)
        out_prod = (math.log(k) - torch.logsumexp(-g, dim=-1)).clamp_min(0.0)
    return out_var, out_prod


def _kl_to_mixture(
    loc: torch.Tensor,
    scale: torch.Tensor,
    variational: bool,
    product: bool,
    chunk_size: int | None,
) -> torch.Tensor:
    loc, scale = _check_loc_scale(loc, scale)
    batch, (k, d) = loc.shape[:-2], loc.shape[-2:]
    loc, scale = loc.reshape(-1, k, d), scale.reshape(-1, k, d)
    n = loc.shape[0]
    step = n if chunk_size is None else max(int(chunk_size), 1)
    # The fused kernel works in place: use the differentiable formulas when autograd records.
    needs_grad = torch.is_grad_enabled() and (loc.requires_grad or scale.requires_grad)
    terms = _mixture_kl_terms_autograd if needs_grad else _mixture_kl_terms
    parts = []
    for start in range(0, max(n, 1), max(step, 1)):
        v, p = terms(loc[start : start + step], scale[start : start + step], variational, product)
        if v is not None and p is not None:
            parts.append(0.5 * (v + p))
        else:
            parts.append(v if v is not None else p)
    out = parts[0] if len(parts) == 1 else torch.cat(parts)
    return out.reshape(*batch, k)


def variational_kl_to_mixture(
    loc: torch.Tensor, scale: torch.Tensor, *, chunk_size: int | None = None
) -> torch.Tensor:
    """Variational approximation of ``KL(p_i || 1/K sum_k p_k)`` for each component i.

    ``D_var_i = log K - logsumexp_k(-KL(p_i || p_k))``, an upper bound of the true divergence
    (Durrieu, Thiran & Kelly 2012). Exactly 0 when all components coincide, tends to ``log K``
    for far-apart ones.

    Args:
        loc (torch.Tensor): means, shape ``[..., K, D]``.
        scale (torch.Tensor): standard deviations, shape ``[..., K, D]``.
        chunk_size (int, optional): process the flattened leading dims in blocks of this many
            rows (bounds the ``[rows, K, K]`` temporaries). Defaults to all at once.

    Returns:
        torch.Tensor: ``[..., K]`` divergences (>= 0).

    Examples:
        >>> import torch
        >>> loc = torch.tensor([[0.0], [100.0]])
        >>> variational_kl_to_mixture(loc, torch.ones(2, 1))  # far apart: log 2
        tensor([0.6931, 0.6931])
    """
    return _kl_to_mixture(loc, scale, True, False, chunk_size)


def product_kl_to_mixture(
    loc: torch.Tensor, scale: torch.Tensor, *, chunk_size: int | None = None
) -> torch.Tensor:
    """Product-of-Gaussians approximation of ``KL(p_i || 1/K sum_k p_k)`` for each component i.

    ``D_prod_i = max(0, log K - H(p_i) - logsumexp_k log N(mu_i; mu_k, sigma_i^2 + sigma_k^2))``,
    a lower bound of the true divergence (Jensen's inequality on the cross-entropy; Durrieu,
    Thiran & Kelly 2012). Computed in a scale-free form (no ``2 pi`` constants or absolute
    log-variances that cancel).

    Args:
        loc (torch.Tensor): means, shape ``[..., K, D]``.
        scale (torch.Tensor): standard deviations, shape ``[..., K, D]``.
        chunk_size (int, optional): rows per block, as in :func:`variational_kl_to_mixture`.

    Returns:
        torch.Tensor: ``[..., K]`` divergences (>= 0).

    Examples:
        >>> import torch
        >>> product_kl_to_mixture(torch.zeros(4, 3), torch.ones(4, 3))  # identical: 0
        tensor([0., 0., 0., 0.])
    """
    return _kl_to_mixture(loc, scale, False, True, chunk_size)


def kl_to_mixture(
    loc: torch.Tensor,
    scale: torch.Tensor,
    method: Literal["average", "variational", "product"] = "average",
    *,
    chunk_size: int | None = None,
) -> torch.Tensor:
    """Approximate ``KL(p_i || 1/K sum_k p_k)`` for each of K diagonal Gaussians ``p_i``.

    This is the per-action term of the causal action influence estimator
    ``C(s) ~= 1/K sum_i KL(p_i || 1/K sum_k p_k)`` (Seitzer, Schölkopf & Martius 2021,
    https://arxiv.org/abs/2106.03443), approximated after Durrieu, Thiran & Kelly (2012).

    Args:
        loc (torch.Tensor): means, shape ``[..., K, D]``.
        scale (torch.Tensor): standard deviations (> 0), shape ``[..., K, D]``.
        method (str): ``"average"`` (default, the mean of the two approximations, as in the
            CAI reference), ``"variational"`` (upper bound) or ``"product"`` (lower bound).
        chunk_size (int, optional): process the flattened leading dims in blocks of this many
            rows; a few hundred keeps the ``[rows, K, K]`` temporaries in cache. Defaults to all
            at once.

    Returns:
        torch.Tensor: ``[..., K]`` per-component divergences in nats, float32 (or float64 for
        float64 inputs). Average them over the last dim for the CAI score.

    Examples:
        >>> import torch
        >>> loc = torch.randn(5, 32, 3)  # 5 states, 32 candidate actions, 3-d target
        >>> scale = torch.rand(5, 32, 3) + 0.3
        >>> kl = kl_to_mixture(loc, scale)
        >>> kl.shape
        torch.Size([5, 32])
        >>> bool((kl_to_mixture(loc, scale, "product") <= kl).all())
        True
        >>> bool((kl <= kl_to_mixture(loc, scale, "variational")).all())
        True
    """
    if method not in ("average", "variational", "product"):
        raise ValueError(
            f"Unknown KL approximation method {method!r}: use 'average', 'variational' or "
            "'product'."
        )
    return _kl_to_mixture(loc, scale, method != "product", method != "variational", chunk_size)
