"""SMORL's goal relabelling of replay samples: original, imagined and future-matched goals.

SMORL (Zadaianchuk, Seitzer & Martius, ICLR 2021, https://arxiv.org/abs/2011.14381, sec. 3.3 and
the reference code) relabels every sampled batch: a share keeps the episode's goal, a share gets
an *imagined* goal (the same object, a position from the goal-space density) and the rest a
*future* goal: the same object's position at a later step of the episode -- only at steps where
that object was matched (``||z_what_k - z_what_g|| < alpha``). Rewards are then recomputed with
eq. (7) (:class:`~torchrl_oc.smorl.MatchingReward`). Reference mix: 10 / 50 / 40 %.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from torchrl_oc.smorl.goal_space import GoalSpaceDensity
from torchrl_oc.smorl.matching_reward import MatchingReward

__all__ = ["ORIGINAL", "IMAGINED", "FUTURE", "SMORLRelabeler"]

#: values of ``source_key``: where a sample's goal came from
ORIGINAL, IMAGINED, FUTURE = 0, 1, 2


def _next(key: NestedKey) -> tuple:
    return ("next", key) if isinstance(key, str) else ("next", *key)


class SMORLRelabeler:
    """Relabel a batch of stored transitions with original / imagined / future-matched goals.

    Reference: SMORL, https://arxiv.org/abs/2011.14381 (relabelling mix 10 / 50 / 40).

    For a batch of ``B`` transitions read from storage indices ``index``, exactly
    ``round(p_orig B)`` rows keep their goal, ``round(p_imag B)`` get an imagined one and the
    rest a future one (rows assigned at random). A future goal for the transition at index
    ``i`` is drawn uniformly from the next-state slots of transitions ``i .. i + W - 1`` of the
    same episode (the window stops at the first ``done``; ``W = max_episode_steps``) at which
    the goal's object was matched, i.e. from states ``t + 1 .. T``; a row without any such step
    gets an imagined goal instead (and is counted so in ``source_key``). The goal is written to
    ``goal_key`` and ``("next", goal_key)``, then ``reward`` recomputes the rewards (and its
    match / solved flags) of the whole batch. ``source_key`` records each row's goal source
    (:data:`ORIGINAL`, :data:`IMAGINED`, :data:`FUTURE`).

    Episodes must be stored whole and contiguously (a collector batch of full episodes, e.g.
    ``reset_at_each_iter=True``; :class:`SMORLReplayBuffer` takes ``[N, T]`` batches row by row).

    Args:
        reward (MatchingReward): the reward; its ``alpha`` also decides the matched steps.
        density (GoalSpaceDensity): for imagined positions.

    Keyword Args:
        proportions (sequence of 3 floats): shares of original, imagined, future goals; they
            must be >= 0 and sum to 1. Defaults to ``(0.1, 0.5, 0.4)``.
        max_episode_steps (int): the future window W. Defaults to 50.
        slots_key (NestedKey): the slots (stored under ``"next"`` too). Defaults to ``"slots"``.
        goal_key (NestedKey): defaults to ``"goal"``.
        done_key (NestedKey): episode ends. Defaults to ``("next", "done")``.
        source_key (NestedKey): output. Defaults to ``"goal_source"``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> T, K = 5, 3  # two episodes of 5 steps, 3 one-hot slots moving along x
        >>> where = torch.stack([torch.arange(2 * T + 1.0), torch.zeros(2 * T + 1)], -1)
        >>> where = where[:, None].expand(-1, K, 2)
        >>> def slots(w):
        ...     return TensorDict({"what": torch.eye(K).expand(len(w), K, K), "where": w,
        ...                        "present": torch.ones(len(w), K, dtype=torch.bool)}, [len(w), K])
        >>> goal = TensorDict({"what": torch.eye(K)[[0]].expand(2 * T, K),
        ...                    "where": torch.zeros(2 * T, 2)}, [2 * T])
        >>> done = (torch.arange(2 * T) % T == T - 1)[:, None]
        >>> storage = TensorDict({"slots": slots(where[:-1]), "goal": goal,
        ...                       "next": {"slots": slots(where[1:]), "goal": goal.clone(),
        ...                                "done": done, "reward": torch.zeros(2 * T, 1)}}, [2 * T])
        >>> density = GoalSpaceDensity(2).fit(torch.rand(100, K, 2))
        >>> relabel = SMORLRelabeler(MatchingReward(), density, proportions=(0, 0, 1),
        ...                          max_episode_steps=T)
        >>> index = torch.tensor([0, 3, 5, 9])
        >>> out = relabel(storage[index].clone(), index, storage)
        >>> x = out["goal", "where"][:, 0]  # a future x: after the step, within the episode
        >>> bool(((x >= index + 1) & (x <= torch.tensor([5, 5, 10, 10]))).all())
        True
        >>> bool(torch.allclose(out["next", "reward"][:, 0], -(x - (index + 1))))  # recomputed
        True
    """

    def __init__(
        self,
        reward: MatchingReward,
        density: GoalSpaceDensity,
        *,
        proportions: Sequence[float] = (0.1, 0.5, 0.4),
        max_episode_steps: int = 50,
        slots_key: NestedKey = "slots",
        goal_key: NestedKey = "goal",
        done_key: NestedKey = ("next", "done"),
        source_key: NestedKey = "goal_source",
    ) -> None:
        proportions = tuple(float(p) for p in proportions)
        if len(proportions) != 3 or min(proportions) < 0 or abs(sum(proportions) - 1) > 1e-6:
            raise ValueError(
                f"proportions must be three shares (original, imagined, future) >= 0 summing "
                f"to 1, got {proportions!r} (the reference is (0.1, 0.5, 0.4))."
            )
        if isinstance(max_episode_steps, bool) or not isinstance(max_episode_steps, int):
            raise ValueError(f"max_episode_steps must be an int, got {max_episode_steps!r}.")
        if max_episode_steps < 1:
            raise ValueError(f"max_episode_steps must be >= 1, got {max_episode_steps}.")
        self.reward, self.density = reward, density
        self.proportions = proportions
        self.max_episode_steps = max_episode_steps
        self.slots_key, self.goal_key = slots_key, goal_key
        self.done_key, self.source_key = done_key, source_key

    def counts(self, batch_size: int) -> tuple[int, int, int]:
        """Rows with original, imagined and future goals in a batch of ``batch_size``."""
        n_orig = round(self.proportions[0] * batch_size)
        n_imag = min(round(self.proportions[1] * batch_size), batch_size - n_orig)
        return n_orig, n_imag, batch_size - n_orig - n_imag

    @torch.no_grad()
    def future_goals(
        self,
        index: torch.Tensor,
        goal_what: torch.Tensor,
        storage: TensorDictBase,
        *,
        generator: torch.Generator | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Future-matched positions for the transitions at ``index`` ``[n]``.

        Returns:
            ``(where, found)``: ``[n, D_where]`` and ``[n]`` bool (``False``: no matched step).
        """
        n_stored = storage.shape[0]
        w = self.max_episode_steps
        offsets = torch.arange(w, device=index.device)
        cand = (index[:, None] + offsets) % n_stored  # [n, W]
        slots_key = _next(self.slots_key)
        needed = [(*slots_key, name) for name in ("what", "where", "present")]
        window = storage.select(*needed, self.done_key)[cand.reshape(-1)].reshape(*cand.shape)
        slots = window.get(slots_key)  # [n, W, K]
        done = window.get(self.done_key).reshape(*cand.shape).bool()
        # steps up to and including the first done: no done strictly before
        before_end = (done.long().cumsum(-1) - done.long()) == 0
        d_where = self.density.dim
        distance, matched, k_star = self.reward.match(
            slots.get("what"),
            slots.get("where"),
            slots.get("present"),
            goal_what[:, None].expand(-1, w, -1),
            torch.zeros(*cand.shape, d_where, device=index.device),
        )
        valid = before_end & matched
        found = valid.any(-1)
        weights = torch.where(
            found[:, None], valid.float(), torch.ones_like(valid, dtype=torch.float)
        )
        step = torch.multinomial(weights, 1, generator=generator).squeeze(-1)  # [n]
        rows = torch.arange(cand.shape[0], device=index.device)
        where = slots.get("where")[rows, step, k_star[rows, step], :d_where]
        return where, found

    def __call__(
        self,
        batch: TensorDictBase,
        index: torch.Tensor,
        storage: TensorDictBase,
        *,
        generator: torch.Generator | None = None,
    ) -> TensorDictBase:
        """Relabel ``batch`` (the transitions at storage ``index``) in place and return it.

        Args:
            batch (TensorDictBase): ``[B]`` transitions with the slots, goal, ``"next"`` slots.
            index (torch.Tensor): ``[B]`` their storage indices.
            storage (TensorDictBase): the stored transitions (indexable by storage index).

        Keyword Args:
            generator (torch.Generator, optional): for the row split, positions and steps.
        """
        if batch.batch_dims != 1:
            raise ValueError(f"Expected a flat [B] batch, got batch shape {tuple(batch.shape)}.")
        index = torch.as_tensor(index).reshape(-1)
        b = batch.shape[0]
        if index.shape[0] != b:
            raise ValueError(f"{index.shape[0]} indices for a batch of {b}.")
        n_orig, n_imag, n_fut = self.counts(b)
        perm = torch.randperm(b, generator=generator)
        source = torch.full((b,), ORIGINAL, dtype=torch.long)
        imag_rows, fut_rows = perm[n_orig : n_orig + n_imag], perm[n_orig + n_imag :]
        goal_what = batch.get((*_as_tuple(self.goal_key), "what"))
        goal_where = batch.get((*_as_tuple(self.goal_key), "where")).clone()
        if n_fut:
            where, found = self.future_goals(
                index[fut_rows], goal_what[fut_rows], storage, generator=generator
            )
            goal_where[fut_rows[found]] = where[found].to(goal_where.dtype)
            source[fut_rows[found]] = FUTURE
            imag_rows = torch.cat([imag_rows, fut_rows[~found]])
        if imag_rows.numel():
            goal_where[imag_rows] = self.density.sample(
                imag_rows.numel(), what=goal_what[imag_rows], generator=generator
            ).to(goal_where)
            source[imag_rows] = IMAGINED
        goal_key = _as_tuple(self.goal_key)
        batch.set((*goal_key, "where"), goal_where)
        next_goal = ("next", *goal_key)
        if batch.get(next_goal, None) is not None:
            batch.set((*next_goal, "where"), goal_where.clone())
            batch.set((*next_goal, "what"), goal_what.clone())
        batch.set(self.source_key, source)
        return self.reward(batch)


def _as_tuple(key: NestedKey) -> tuple:
    return (key,) if isinstance(key, str) else tuple(key)
