"""A density over slot positions (``z_where``), fitted to pre-training data, to imagine goals.

SMORL (Zadaianchuk, Seitzer & Martius, ICLR 2021, https://arxiv.org/abs/2011.14381) imagines a
goal by keeping one slot's appearance and giving it a position "sampled from a distribution
fitted to positions seen in the pre-training data". :class:`GoalSpaceDensity` is that
distribution: a Gaussian kernel density estimate (Scott's bandwidth per dimension) over the
``where`` of the present slots of the data, clipped to the box the data spans.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["GoalSpaceDensity"]


class GoalSpaceDensity(nn.Module):
    """Kernel density over positions, fitted to pre-training slots, with seeded sampling.

    Reference: SMORL, https://arxiv.org/abs/2011.14381 (sec. 3.3, goal sampling).

    The fitted points and bandwidth are buffers: they are saved with ``state_dict`` (a resumed
    run samples from the same density).

    Args:
        dim (int): size of a position (2 for xy).

    Keyword Args:
        max_points (int): points kept by :meth:`fit` (a uniform subsample). Defaults to 10000.
        bandwidth_scale (float): multiplies Scott's bandwidth. Defaults to 1.

    Examples:
        >>> import torch
        >>> density = GoalSpaceDensity(2)
        >>> where = torch.rand(1000, 4, 2)  # 1000 states with 4 slots each
        >>> present = torch.ones(1000, 4, dtype=torch.bool)
        >>> _ = density.fit(where, present, generator=torch.Generator().manual_seed(0))
        >>> goals = density.sample(5, generator=torch.Generator().manual_seed(1))
        >>> goals.shape, bool(((goals >= 0) & (goals <= 1)).all())
        (torch.Size([5, 2]), True)
    """

    def __init__(self, dim: int, *, max_points: int = 10000, bandwidth_scale: float = 1.0) -> None:
        super().__init__()
        if isinstance(dim, bool) or not isinstance(dim, int) or dim < 1:
            raise ValueError(f"dim must be a positive int, got {dim!r}.")
        if not (isinstance(bandwidth_scale, (int, float)) and bandwidth_scale >= 0):
            raise ValueError(f"bandwidth_scale must be >= 0, got {bandwidth_scale!r}.")
        self.dim, self.max_points, self.bandwidth_scale = dim, int(max_points), bandwidth_scale
        self.register_buffer("points", torch.zeros(0, dim))
        self.register_buffer("bandwidth", torch.zeros(dim))
        self.register_buffer("low", torch.zeros(dim))
        self.register_buffer("high", torch.zeros(dim))

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        points = state_dict.get(prefix + "points")
        if points is not None:  # the number of fitted points is data-dependent
            self.points = torch.empty_like(points)
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    @property
    def fitted(self) -> bool:
        return self.points.shape[0] > 0

    @torch.no_grad()
    def fit(
        self,
        where: torch.Tensor,
        present: torch.Tensor | None = None,
        *,
        generator: torch.Generator | None = None,
    ) -> GoalSpaceDensity:
        """Fit to the positions of the present slots.

        Args:
            where (torch.Tensor): ``[*B, K, D+]`` slot positions (the first ``dim`` entries).
            present (torch.Tensor, optional): ``[*B, K]`` bool; ``None``: all present.

        Keyword Args:
            generator (torch.Generator, optional): for the subsample.

        Returns:
            self
        """
        if where.shape[-1] < self.dim:
            raise ValueError(f"where has size {where.shape[-1]} < dim={self.dim}.")
        points = where[..., : self.dim].reshape(-1, self.dim).float()
        if present is not None:
            if present.shape != where.shape[:-1]:
                raise ValueError(
                    f"present has shape {tuple(present.shape)}; expected {tuple(where.shape[:-1])}."
                )
            points = points[present.reshape(-1).bool()]
        if points.shape[0] < 2:
            raise ValueError(
                f"GoalSpaceDensity.fit needs at least 2 present positions, got {points.shape[0]}."
            )
        if not torch.isfinite(points).all():
            raise ValueError("GoalSpaceDensity.fit got NaN or inf positions.")
        if points.shape[0] > self.max_points:
            keep = torch.randperm(points.shape[0], generator=generator)[: self.max_points]
            points = points[keep]
        n = points.shape[0]
        scott = n ** (-1.0 / (self.dim + 4))
        self.points = points.clone()
        self.bandwidth = points.std(0) * scott * self.bandwidth_scale
        self.low, self.high = points.min(0).values, points.max(0).values
        return self

    def sample(self, n: int, *, generator: torch.Generator | None = None) -> torch.Tensor:
        """``n`` positions ``[n, dim]``: a fitted point plus Gaussian noise, clipped to the data box."""
        if not self.fitted:
            raise RuntimeError("GoalSpaceDensity.sample before fit(): fit it to pre-training data.")
        idx = torch.randint(self.points.shape[0], (n,), generator=generator)
        noise = torch.randn(n, self.dim, generator=generator) * self.bandwidth
        return torch.maximum(torch.minimum(self.points[idx] + noise, self.high), self.low)

    def mean_std(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and standard deviation of the fitted points (for input normalisation)."""
        if not self.fitted:
            raise RuntimeError("GoalSpaceDensity.mean_std before fit().")
        return self.points.mean(0), self.points.std(0).clamp_min(1e-6)
