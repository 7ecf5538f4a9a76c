"""When and how much the CAI transition model trains during RL (the reference schedule)."""

from __future__ import annotations

import dataclasses

__all__ = ["CAISchedule", "RELEASE_MULTIPLIERS"]

RELEASE_MULTIPLIERS: dict[str, float] = {
    "prio": 2,  # experiments/2-prioritization/pickandplace_cai_prio.gin (defaults)
    "bonus": 2,  # experiments/3-exploration/pickandplace_cai_bonus.gin (defaults)
    "act": 2,  # experiments/3-exploration/pickandplace_cai_active.gin (defaults)
    "all": 2,  # experiments/4-other/pickandplace_cai_all.gin (defaults)
    "active+bonus": 4,  # experiments/3-exploration/pickandplace_cai_active+bonus.gin
    "intrinsic": 4,  # experiments/3-exploration/pickandplace_cai_intrinsic.gin
}
"""Model steps per new transition after the first call (``multiplier_start`` and
``multiplier_interm``) in martius-lab/cid-in-rl's FetchPickAndPlace config of each CAI variant."""


@dataclasses.dataclass(frozen=True)
class CAISchedule:
    """Online training schedule of the CAI transition model, in episodes.

    The reference schedule of Seitzer, Schölkopf & Martius, "Causal Influence Detection for
    Improving Efficiency in Reinforcement Learning", NeurIPS 2021,
    https://arxiv.org/abs/2106.03443 (and their released configs): after ``warmup_episodes``
    episodes, and then every ``train_every`` episodes, the model takes
    ``train_every * episode_len * multiplier`` gradient steps. The multiplier is
    ``multiplier_initial`` at the first call, ``multiplier`` until ``recent_from``, then
    ``multiplier`` with a share ``p_recent`` of every batch drawn from the latest ``train_every``
    episodes until ``end_from``, then ``multiplier_end`` (still with the recent share), and no
    training from ``stop_after`` on. The released configs keep ``multiplier=2`` for every
    variant except active exploration with the bonus and the intrinsic-only run, which use 4
    (:meth:`reference`, :data:`RELEASE_MULTIPLIERS`).

    Args:
        warmup_episodes (int): episodes stored before the first training call. Defaults to 200.
        train_every (int): episodes between training calls. Defaults to 100.
        episode_len (int): transitions per episode, for the step count. Defaults to 50.
        multiplier_initial (float): steps per new transition at the first call. Defaults to 8.
        multiplier (float): steps per new transition afterwards. Defaults to 2.
        multiplier_end (float): steps per new transition from ``end_from`` on. Defaults to 1.
        recent_from (int): episode from which ``p_recent`` applies. Defaults to 1200.
        end_from (int): episode from which ``multiplier_end`` applies. Defaults to 5200.
        stop_after (int): episode from which the model no longer trains. Defaults to 10200.
        p_recent (float): share of samples from the latest ``train_every`` episodes.
            Defaults to 0.25.

    Examples:
        >>> schedule = CAISchedule.reference("all")
        >>> schedule.at(199), schedule.at(250), schedule.at(299), schedule.at(1299)
        ((True, 40000, 0.0), (False, 0, 0.0), (True, 10000, 0.0), (True, 10000, 0.25))
        >>> schedule.total_steps(3000)
        320000
    """

    warmup_episodes: int = 200
    train_every: int = 100
    episode_len: int = 50
    multiplier_initial: float = 8
    multiplier: float = 2
    multiplier_end: float = 1
    recent_from: int = 1200
    end_from: int = 5200
    stop_after: int = 10200
    p_recent: float = 0.25

    def __post_init__(self) -> None:
        for name in ("warmup_episodes", "train_every", "episode_len"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}.")
        for name in ("multiplier_initial", "multiplier", "multiplier_end"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}.")
        if not 0.0 <= self.p_recent < 1.0:
            raise ValueError(f"p_recent must be in [0, 1), got {self.p_recent!r}.")

    @classmethod
    def reference(cls, variant: str = "all", **overrides) -> CAISchedule:
        """The released schedule of a CAI variant, with ``overrides`` on top.

        Args:
            variant (str): a key of :data:`RELEASE_MULTIPLIERS` (``"prio"``, ``"bonus"``,
                ``"act"``, ``"all"``, ``"active+bonus"`` or ``"intrinsic"``). Defaults to
                ``"all"``.
            **overrides: any field, e.g. ``warmup_episodes`` or ``multiplier``.
        """
        if variant not in RELEASE_MULTIPLIERS:
            raise ValueError(
                f"unknown CAI variant {variant!r} for the released schedule; "
                f"use one of {sorted(RELEASE_MULTIPLIERS)}, or build CAISchedule(...) directly."
            )
        overrides.setdefault("multiplier", RELEASE_MULTIPLIERS[variant])
        return cls(**overrides)

    def at(self, episode: int) -> tuple[bool, int, float]:
        """What happens once episode ``episode`` (0-based) has been stored.

        Returns:
            tuple: ``(train, gradient_steps, p_recent)``.
        """
        if episode >= self.stop_after or episode + 1 < self.warmup_episodes:
            return False, 0, 0.0
        if (episode + 1 - self.warmup_episodes) % self.train_every != 0:
            return False, 0, 0.0
        samples = self.train_every * self.episode_len
        if episode + 1 == self.warmup_episodes:
            return True, int(samples * self.multiplier_initial), 0.0
        if episode < self.recent_from:
            return True, int(samples * self.multiplier), 0.0
        if episode < self.end_from:
            return True, int(samples * self.multiplier), self.p_recent
        return True, int(samples * self.multiplier_end), self.p_recent

    def total_steps(self, episodes: int) -> int:
        """Gradient steps of the schedule over the first ``episodes`` episodes."""
        return sum(self.at(e)[1] for e in range(episodes))
