"""A density over slot positions (``z_where``), fitted to pre-training data, to imagine goals.

SMORL (Zadaianchuk, Seitzer & Martius, ICLR 2021, https://arxiv.org/abs/2011.14381) imagines a
goal by keeping one slot's appearance and giving it a position "sampled from a distribution
fitted to positions seen in the pre-training data". :class:`GoalSpaceDensity` is that
distribution: a Gaussian kernel density estimate (Scott's bandwidth per dimension) over the
``where`` of the present slots of the data, clipped to the box the data spans.

With ``what_alpha`` the density is per object. :meth:`fit` groups the points by ``what``
(greedily: the first ungrouped point and every ungrouped one within ``what_alpha`` of it), and a
goal for a slot with appearance ``what`` draws its position from the group whose mean ``what``
is nearest, with that group's kernel bandwidth. That keeps each object's goals where that object
has been seen: learned slots' ``where`` of the arm (the centroid and spread of the whole arm's
mask) and of a puck lie in different regions, and a pooled density gives 34 % of a 2-puck
scene's imagined puck goals an arm-like spread, which no push can reach (none per object;
``benchmarks/results/slot_presence.json``).
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["GoalSpaceDensity", "UniformGoalBox"]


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
        what_alpha (float, optional): per-object sampling (see the module docstring): the
            largest ``what`` distance of a fitted point to the goal's ``what`` (e.g. the
            matching reward's ``alpha``). ``None`` (default): one density pooled over all slots.

    Examples:
        >>> import torch
        >>> density = GoalSpaceDensity(2)
        >>> where = torch.rand(1000, 4, 2)  # 1000 states with 4 slots each
        >>> present = torch.ones(1000, 4, dtype=torch.bool)
        >>> _ = density.fit(where, present, generator=torch.Generator().manual_seed(0))
        >>> goals = density.sample(5, generator=torch.Generator().manual_seed(1))
        >>> goals.shape, bool(((goals >= 0) & (goals <= 1)).all())
        (torch.Size([5, 2]), True)

        Per object: slot 0 (``what`` 0) is always near 0, slot 1 (``what`` 1) near 10:

        >>> where = torch.stack([torch.rand(500, 2), 10 + torch.rand(500, 2)], 1)
        >>> what = torch.tensor([[0.0], [1.0]]).expand(500, 2, 1)
        >>> density = GoalSpaceDensity(2, what_alpha=0.5).fit(where, what=what)
        >>> goals = density.sample(4, what=torch.tensor([[0.0], [1.0], [1.0], [0.1]]))
        >>> (goals[:, 0] > 5).tolist()
        [False, True, True, False]
    """

    def __init__(
        self,
        dim: int,
        *,
        max_points: int = 10000,
        bandwidth_scale: float = 1.0,
        what_alpha: float | None = None,
    ) -> None:
        super().__init__()
        if isinstance(dim, bool) or not isinstance(dim, int) or dim < 1:
            raise ValueError(f"dim must be a positive int, got {dim!r}.")
        if not (isinstance(bandwidth_scale, (int, float)) and bandwidth_scale >= 0):
            raise ValueError(f"bandwidth_scale must be >= 0, got {bandwidth_scale!r}.")
        if what_alpha is not None and not (
            isinstance(what_alpha, (int, float)) and not isinstance(what_alpha, bool)
            and what_alpha > 0
        ):  # fmt: skip
            raise ValueError(f"what_alpha must be a number > 0 or None, got {what_alpha!r}.")
        self.dim, self.max_points, self.bandwidth_scale = dim, int(max_points), bandwidth_scale
        self.what_alpha = None if what_alpha is None else float(what_alpha)
        self.register_buffer("points", torch.zeros(0, dim))
        # per object: the points sorted by group, each group's mean what, first point, size
        # and bandwidth
        self.register_buffer("group_what", torch.zeros(0, 0))
        self.register_buffer("group_start", torch.zeros(0, dtype=torch.long))
        self.register_buffer("group_size", torch.zeros(0, dtype=torch.long))
        self.register_buffer("group_bandwidth", torch.zeros(0, dim))
        self.register_buffer("bandwidth", torch.zeros(dim))
        self.register_buffer("low", torch.zeros(dim))
        self.register_buffer("high", torch.zeros(dim))

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        groups = ("group_what", "group_start", "group_size", "group_bandwidth")
        if self.what_alpha is None:  # a pooled density saved before the groups existed
            for name in groups:
                state_dict.setdefault(prefix + name, torch.zeros_like(getattr(self, name)[:0]))
        # the number of fitted points and of groups is data-dependent
        for name in ("points", *groups):
            saved = state_dict.get(prefix + name)
            if saved is not None:
                setattr(self, name, torch.empty_like(saved))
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
        what: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> GoalSpaceDensity:
        """Fit to the positions of the present slots.

        Args:
            where (torch.Tensor): ``[*B, K, D+]`` slot positions (the first ``dim`` entries).
            present (torch.Tensor, optional): ``[*B, K]`` bool; ``None``: all present.

        Keyword Args:
            what (torch.Tensor, optional): ``[*B, K, D_what]`` the slots' appearances; needed
                with ``what_alpha`` (per-object sampling), ignored without it.
            generator (torch.Generator, optional): for the subsample.

        Returns:
            self
        """
        if where.shape[-1] < self.dim:
            raise ValueError(f"where has size {where.shape[-1]} < dim={self.dim}.")
        points = where[..., : self.dim].reshape(-1, self.dim).float()
        keys = None
        if self.what_alpha is not None:
            if what is None or what.shape[:-1] != where.shape[:-1]:
                raise ValueError(
                    f"GoalSpaceDensity(what_alpha={self.what_alpha}) samples per object: fit it "
                    f"with what= of shape [{', '.join(map(str, where.shape[:-1]))}, D_what] "
                    f"(the slots' appearances), got {None if what is None else tuple(what.shape)}."
                )
            keys = what.reshape(-1, what.shape[-1]).float()
        if present is not None:
            if present.shape != where.shape[:-1]:
                raise ValueError(
                    f"present has shape {tuple(present.shape)}; expected {tuple(where.shape[:-1])}."
                )
            points = points[present.reshape(-1).bool()]
            keys = None if keys is None else keys[present.reshape(-1).bool()]
        if points.shape[0] < 2:
            raise ValueError(
                f"GoalSpaceDensity.fit needs at least 2 present positions, got {points.shape[0]}."
            )
        if not torch.isfinite(points).all():
            raise ValueError("GoalSpaceDensity.fit got NaN or inf positions.")
        if points.shape[0] > self.max_points:
            keep = torch.randperm(points.shape[0], generator=generator)[: self.max_points]
            points = points[keep]
            keys = None if keys is None else keys[keep]
        n = points.shape[0]
        scott = n ** (-1.0 / (self.dim + 4))
        self.points = points.clone() if keys is None else self._fit_groups(points, keys)
        self.bandwidth = points.std(0) * scott * self.bandwidth_scale
        self.low, self.high = points.min(0).values, points.max(0).values
        return self

    def _fit_groups(self, points: torch.Tensor, keys: torch.Tensor) -> torch.Tensor:
        """Group the points by ``what`` (see the module docstring); the points sorted by group."""
        group = torch.full((points.shape[0],), -1, dtype=torch.long)
        whats, bandwidths, sizes = [], [], []
        while bool((group < 0).any()):
            first = int((group < 0).nonzero()[0, 0])
            members = (group < 0) & ((keys - keys[first]).norm(dim=-1) < self.what_alpha)
            group[members] = len(sizes)
            m = int(members.sum())
            std = points[members].std(0) if m > 1 else torch.zeros(self.dim)
            bandwidths.append(std * m ** (-1.0 / (self.dim + 4)) * self.bandwidth_scale)
            whats.append(keys[members].mean(0))
            sizes.append(m)
        self.group_what = torch.stack(whats)
        self.group_size = torch.tensor(sizes, dtype=torch.long)
        self.group_start = torch.cumsum(self.group_size, 0) - self.group_size
        self.group_bandwidth = torch.stack(bandwidths)
        return points[torch.argsort(group, stable=True)].clone()

    def sample(
        self,
        n: int,
        *,
        what: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """``n`` positions ``[n, dim]``: a fitted point plus Gaussian noise, clipped to the data box.

        With ``what_alpha`` and ``what`` (``[n, D_what]``, the goals' appearances), each point is
        drawn from the group of the goal's object (see the module docstring).
        """
        if not self.fitted:
            raise RuntimeError("GoalSpaceDensity.sample before fit(): fit it to pre-training data.")
        if self.what_alpha is not None and what is not None:
            if what.shape != (n, self.group_what.shape[-1]):
                raise ValueError(
                    f"what must be [{n}, {self.group_what.shape[-1]}] (one appearance per "
                    f"goal), got {tuple(what.shape)}."
                )
            # the nearest group, then a uniform point of it (torch.multinomial over all the
            # points of the nearest-what mask took 25 ms for 128 goals and 6,000 points)
            g = torch.cdist(what.float().to(self.group_what.device), self.group_what).argmin(-1)
            u = torch.rand(n, generator=generator)
            offset = (u * self.group_size[g]).long().clamp_max(self.group_size[g] - 1)
            idx = self.group_start[g] + offset
            bandwidth = self.group_bandwidth[g]
        else:
            idx = torch.randint(self.points.shape[0], (n,), generator=generator)
            bandwidth = self.bandwidth
        noise = torch.randn(n, self.dim, generator=generator) * bandwidth
        return torch.maximum(torch.minimum(self.points[idx] + noise, self.high), self.low)

    def mean_std(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and standard deviation of the fitted points (for input normalisation)."""
        if not self.fitted:
            raise RuntimeError("GoalSpaceDensity.mean_std before fit().")
        return self.points.mean(0), self.points.std(0).clamp_min(1e-6)


class UniformGoalBox(nn.Module):
    """Goal positions uniform over a box: the authors' goal sampling, in place of the density.

    Reference: SMORL's code (martius-lab/SMORL, ``rlkit/envs/gt_wrapper.py``,
    ``_sample_z_where_prior``): imagined and exploration goals are drawn uniformly from the
    env's goal box, which is also where objects start and evaluation goals lie. The same
    interface as :class:`GoalSpaceDensity` (``fit`` keeps the box and only checks the data's
    size, ``sample``, ``mean_std``, ``dim``), so it can replace it in
    :class:`~torchrl_oc.smorl.SMORLGoalSampler` and :class:`~torchrl_oc.smorl.SMORLRelabeler`.

    Args:
        low, high (sequence of float): the box's corners (``dim`` numbers each, ``low < high``).

    Examples:
        >>> import torch
        >>> box = UniformGoalBox([1.15, 0.5], [1.45, 1.0])
        >>> goals = box.sample(1000, generator=torch.Generator().manual_seed(0))
        >>> goals.shape, bool(((goals >= box.low) & (goals <= box.high)).all())
        (torch.Size([1000, 2]), True)
        >>> [round(v, 3) for v in box.mean_std()[0].tolist()]
        [1.3, 0.75]
    """

    what_alpha = None

    def __init__(self, low, high) -> None:
        super().__init__()
        low = torch.as_tensor(low, dtype=torch.float32).flatten()
        high = torch.as_tensor(high, dtype=torch.float32).flatten()
        if low.shape != high.shape or low.numel() < 1 or not bool((low < high).all()):
            raise ValueError(
                f"UniformGoalBox needs low < high of the same size, got {low.tolist()} and "
                f"{high.tolist()}."
            )
        self.dim = low.numel()
        self.register_buffer("low", low)
        self.register_buffer("high", high)

    @property
    def fitted(self) -> bool:
        return True

    def fit(self, where: torch.Tensor, present=None, *, what=None, generator=None):
        """Nothing to fit; checks that ``where`` has positions of size ``dim``."""
        if where.shape[-1] != self.dim:
            raise ValueError(
                f"UniformGoalBox is a box of {self.dim}-d positions, but the slots' where has "
                f"size {where.shape[-1]}: use it with ground-truth slots (xy), or use "
                "GoalSpaceDensity."
            )
        return self

    def sample(
        self, n: int, *, what: torch.Tensor | None = None, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """``n`` positions ``[n, dim]``, uniform in the box (``what`` is not used)."""
        u = torch.rand(n, self.dim, generator=generator)
        return self.low + (self.high - self.low) * u

    def mean_std(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The box's centre and the uniform distribution's standard deviation."""
        return (self.low + self.high) / 2, (self.high - self.low) / 12**0.5
