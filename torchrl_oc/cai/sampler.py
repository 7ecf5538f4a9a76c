"""CAI-prioritized replay (CAI-P): sample episodes by the rank of their total causal influence.

Seitzer, Schölkopf & Martius 2021, https://arxiv.org/abs/2106.03443, section 5.3: episode i gets
priority ``p(i) = 1 / rank_i`` of its total influence ``sum_t C(s_t)`` (rank 1 = highest),
``P(i) = p(i) / sum_j p(j)``; transitions are uniform within the episode; no importance weights.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import MemoryMappedTensor, is_tensor_collection
from tensordict.utils import NestedKey, unravel_key
from torchrl.data.replay_buffers.samplers import Sampler
from torchrl.data.replay_buffers.storages import Storage

__all__ = ["CAIPrioritizedSampler"]

_SCHEMA_VERSION = 1
# up to this many changed episodes are moved in the cached ranking; more trigger a full sort
_MAX_MOVED = 256


def _as_int(cursor: Any, length: int) -> int | None:
    if cursor is None:
        return None
    if isinstance(cursor, torch.Tensor):
        return int(cursor.reshape(-1)[-1]) if cursor.numel() else None
    if isinstance(cursor, slice):
        cursor = range(*cursor.indices(length))
    if isinstance(cursor, range):
        return int(cursor[-1]) if len(cursor) else None
    if isinstance(cursor, (list, tuple)):  # multi-dim cursors: the first entry is the time index
        return _as_int(cursor[0], length) if cursor else None
    return int(cursor)


def _cursor_as_int(storage: Storage) -> int | None:
    """The storage's last written index as a plain int (``None`` if nothing was written).

    torchrl 0.14's ``HERReplayBuffer`` keys its cache on the raw cursor, which may be a tensor
    and then crashes the comparison after wrap-around (STACK.md pitfall 1); we key on an int.
    """
    cursor = getattr(storage, "_last_cursor_index", None)
    if cursor is None:
        cursor = getattr(storage, "_last_cursor", None)
    return _as_int(cursor, len(storage))


class CAIPrioritizedSampler(Sampler):
    """Sample episodes with probability proportional to ``1 / rank`` of their total CAI score.

    CAI-prioritized replay (CAI-P) of Seitzer, Schölkopf & Martius, "Causal Influence Detection
    for Improving Efficiency in Reinforcement Learning", NeurIPS 2021,
    https://arxiv.org/abs/2106.03443::

        p(i) = 1 / rank_i,   rank by  sum_t C(s_t)  over the episode's stored steps (1 = highest)
        P(i) = p(i) / sum_j p(j);   then a transition uniformly within the sampled episode

    There are no importance weights. Episodes are sampled with
    ``torch.multinomial(..., replacement=True, generator=self._rng)`` (the replay buffer sets
    ``_rng`` from its ``generator=``), so a seeded buffer gives reproducible batches.

    **Scores.** The per-transition scores ``C(s_t)`` live in the sampler (a float32 tensor of
    size ``max_capacity``). Send them with ``rb.update_priority(index, scores)`` (``index``: the
    storage indices returned by ``rb.extend``, or ``info["index"]`` of a sample; ``scores``: one
    per index, any shape) when episodes are stored and whenever the buffer is rescored. Writes
    (``extend`` / ``add``) reset the written slots to 0 ("unscored"), so overwritten data never
    keeps an old score. Equal totals (e.g. unscored episodes) get consecutive ranks in storage
    order.

    **Episodes** are read from the storage at sample time from the bool ``end_key`` flags, as
    :class:`torchrl.data.HERReplayBuffer` does (1-D storage only): an episode ends at every done
    step, at ``len - 1`` (a trailing partial episode), and, when the storage is full, at the write
    cursor (the last written index: the newest data ends there, the oldest starts after it). When
    the storage has wrapped, the episode running through the end of the storage into index 0 is
    one episode. The boundaries are cached on ``(len(storage), cursor, is_full)`` and on writes
    through the buffer, and only the ``end_key`` field is read. Fully overwritten episodes leave
    the ranking; a partly overwritten one keeps its remaining steps.

    **Cost.** The ranking is cached and never re-sorted per sample. A score update adds the
    score changes to the episode totals; the next sample moves the changed episodes (up to 256)
    to their new ranks, or sorts all totals once after a larger rescore. A write through the
    buffer rebuilds the boundaries once (one pass over the done flags). Sampling draws ranks from
    the fixed ``1 / rank`` distribution and maps them to episodes. Measured figures (10,000
    episodes x 50 steps): ``benchmarks/results/cai_sampler_speed.json``.

    Args:
        max_capacity (int): size of the storage it samples from (the storage's ``max_size``).

    Keyword Args:
        end_key (NestedKey): the bool done flags marking the last step of each episode. Defaults
            to ``("next", "done")``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
        >>> sampler = CAIPrioritizedSampler(100)
        >>> rb = TensorDictReplayBuffer(storage=LazyTensorStorage(100), sampler=sampler,
        ...                             generator=torch.Generator().manual_seed(0))
        >>> # three episodes of 10 steps
        >>> done = (torch.arange(30) % 10 == 9).unsqueeze(-1)
        >>> index = rb.extend(TensorDict({"obs": torch.arange(30), "next": {"done": done}}, [30]))
        >>> rb.update_priority(index, torch.tensor([0.1, 1.0, 0.5]).repeat_interleave(10))
        >>> sampler.episode_priorities(rb.storage)  # P(i) for episodes 0, 1, 2: ranks 3, 1, 2
        tensor([0.1818, 0.5455, 0.2727], dtype=torch.float64)
        >>> batch = rb.sample(4000)
        >>> torch.bincount(batch["obs"] // 10, minlength=3) / 4000
        tensor([0.1787, 0.5450, 0.2763])
    """

    def __init__(self, max_capacity: int, *, end_key: NestedKey = ("next", "done")) -> None:
        if isinstance(max_capacity, bool) or not isinstance(max_capacity, int) or max_capacity < 1:
            raise ValueError(
                f"max_capacity must be a positive int (the storage's max_size), got "
                f"{max_capacity!r}."
            )
        self._max_capacity = max_capacity
        self.end_key = unravel_key(end_key)
        self._scores = torch.zeros(max_capacity, dtype=torch.float32)
        self._reset_caches()

    # -- caches ----------------------------------------------------------------------------------

    def _reset_caches(self) -> None:
        self._cache_key: tuple | None = None
        self._ends: torch.Tensor | None = None  # [m] last index of each segment (sorted)
        self._wraps = False  # the last segment continues at index 0 (merged into episode 0)
        self._starts: torch.Tensor | None = None  # [E] first storage index of each episode
        self._lengths: torch.Tensor | None = None  # [E]
        self._totals: torch.Tensor | None = None  # [E] float64 sum of scores
        self._order: torch.Tensor | None = None  # [E] episode ids by (-total, id)
        self._sorted_neg: torch.Tensor | None = None  # [E] -totals[_order], ascending
        self._dirty: list[torch.Tensor] = []  # episodes whose total changed since the ranking
        self._rank_weights = torch.zeros(0, dtype=torch.float64)

    def _invalidate_episodes(self) -> None:
        self._cache_key = None
        self._order = None
        self._dirty = []

    @staticmethod
    def _storage_key(storage: Storage) -> tuple:
        return (len(storage), _cursor_as_int(storage), bool(getattr(storage, "_is_full", False)))

    def _read_done(self, storage: Storage, n: int) -> torch.Tensor:
        inner = getattr(storage, "_storage", None)
        if is_tensor_collection(inner):
            # TensorStorage: read one field of the underlying tensordict, not the transitions
            done = inner.get(self.end_key, None)
            done = None if done is None else done[:n]
        else:
            view = storage[:n]
            if isinstance(view, list):
                view = torch.stack(view)
            done = view.get(self.end_key, None) if hasattr(view, "get") else None
        if done is None:
            raise KeyError(
                f"CAIPrioritizedSampler: the episode-end key {self.end_key!r} is not in the "
                "storage. Store the done flags with the transitions (TorchRL's ('next', 'done')) "
                "or pass end_key= where they are."
            )
        return done.reshape(n, -1).any(-1).cpu()

    def _build_episodes(self, storage: Storage) -> None:
        n = len(storage)
        if getattr(storage, "ndim", 1) != 1:
            raise NotImplementedError(
                f"CAIPrioritizedSampler supports 1-D storages only (got ndim={storage.ndim}); "
                "store transitions flat (batch.reshape(-1)) with episode ends marked done."
            )
        max_size = getattr(storage, "max_size", n)
        if max_size > self._max_capacity:
            raise ValueError(
                f"The storage holds up to {max_size} entries but the sampler was built with "
                f"max_capacity={self._max_capacity}: use CAIPrioritizedSampler({max_size})."
            )
        key = self._storage_key(storage)
        boundary = self._read_done(storage, n).numpy().copy()
        is_full, cursor = key[2], key[1]
        if is_full and cursor is not None:
            boundary[cursor % n] = True
        wraps = is_full and not bool(boundary[n - 1])
        boundary[n - 1] = True
        ends_np = np.flatnonzero(boundary)  # numpy: ~6x faster than torch.nonzero here
        starts_np = np.concatenate([[0], ends_np[:-1] + 1])
        totals_np = np.add.reduceat(self._scores[:n].numpy(), starts_np, dtype=np.float64)
        ends, starts = torch.from_numpy(ends_np), torch.from_numpy(starts_np)
        totals = torch.from_numpy(totals_np)
        lengths = ends - starts + 1
        wraps = wraps and len(ends) > 1
        if wraps:
            # the segment ending at n - 1 continues at index 0: one episode (id 0)
            starts = torch.cat([starts[-1:], starts[1:-1]])
            lengths = torch.cat([lengths[:1] + lengths[-1:], lengths[1:-1]])
            totals = torch.cat([totals[:1] + totals[-1:], totals[1:-1]])
        self._ends, self._wraps = ends, wraps
        self._starts, self._lengths, self._totals = starts, lengths, totals
        self._order, self._dirty = None, []
        self._cache_key = key

    def _episode_of(self, index: torch.Tensor) -> torch.Tensor:
        """Episode ids of storage indices ``< len(storage)`` (cached boundaries)."""
        segment = torch.searchsorted(self._ends, index)
        if self._wraps:
            segment = torch.where(segment == len(self._ends) - 1, 0, segment)
        return segment

    def _rerank(self) -> None:
        """Move the few episodes whose total changed to their new ranks (no full sort).

        The order is by decreasing total, ties by episode id (as a stable sort gives). Done in
        numpy, whose small-array calls cost a few microseconds each (torch's cost tens).
        """
        moved = np.unique(np.concatenate([d.numpy() for d in self._dirty]))
        self._dirty = []
        order, sorted_neg = self._order.numpy(), self._sorted_neg.numpy()
        is_moved = np.zeros(len(order), dtype=bool)
        is_moved[moved] = True
        keep = ~is_moved[order]
        rest_order, rest_neg = order[keep], sorted_neg[keep]
        neg = -self._totals.numpy()[moved]
        by_key = np.argsort(neg, kind="stable")  # moved is sorted by id: ties stay by id
        moved, neg = moved[by_key], neg[by_key]
        position = np.searchsorted(rest_neg, neg, side="left")
        hi = np.searchsorted(rest_neg, neg, side="right")
        for j in np.flatnonzero(hi > position):  # equal totals: order by id
            position[j] += np.count_nonzero(rest_order[position[j] : hi[j]] < moved[j])
        self._order = torch.from_numpy(np.insert(rest_order, position, moved))
        self._sorted_neg = torch.from_numpy(np.insert(rest_neg, position, neg))

    def _ensure_ranking(self, storage: Storage) -> None:
        if len(storage) == 0:
            raise RuntimeError(
                "CAIPrioritizedSampler: cannot sample from an empty storage; extend the replay "
                "buffer first."
            )
        if self._cache_key is None or self._storage_key(storage) != self._cache_key:
            self._build_episodes(storage)
        num_episodes = len(self._totals)
        if self._order is not None and self._dirty:
            if sum(len(d) for d in self._dirty) <= _MAX_MOVED:
                self._rerank()
            else:
                self._order = None
        if self._order is None:
            self._order = torch.argsort(self._totals, descending=True, stable=True)
            self._sorted_neg = -self._totals[self._order]
            self._dirty = []
        if len(self._rank_weights) != num_episodes:
            self._rank_weights = 1.0 / torch.arange(1, num_episodes + 1, dtype=torch.float64)

    # -- Sampler API -----------------------------------------------------------------------------

    def sample(self, storage: Storage, batch_size: int) -> tuple[torch.Tensor, dict]:
        """Draw ``batch_size`` storage indices (episodes by ``1/rank``, steps uniform).

        Args:
            storage (Storage): the buffer's storage.
            batch_size (int): number of indices.

        Returns:
            tuple: the indices (``LongTensor [batch_size]``) and an empty info dict.
        """
        self._ensure_ranking(storage)
        rank = torch.multinomial(
            self._rank_weights, batch_size, replacement=True, generator=self._rng
        )
        episode = self._order[rank]
        lengths = self._lengths[episode]
        u = torch.rand(batch_size, generator=self._rng, dtype=torch.float64)
        offset = torch.minimum((u * lengths).long(), lengths - 1)
        index = (self._starts[episode] + offset) % len(storage)
        return index, {}

    def _as_index(self, index: int | torch.Tensor) -> torch.Tensor:
        if isinstance(index, tuple):
            raise ValueError(
                "CAIPrioritizedSampler supports 1-D storages only: pass a flat index tensor."
            )
        index = torch.as_tensor(index).reshape(-1)
        if index.dtype == torch.bool or index.is_floating_point():
            raise ValueError(f"index must hold integer storage indices, got dtype {index.dtype}.")
        index = index.long().cpu()
        if index.numel() and (index.min() < 0 or index.max() >= self._max_capacity):
            raise IndexError(
                f"index out of range [0, {self._max_capacity}): got values in "
                f"[{int(index.min())}, {int(index.max())}]."
            )
        return index

    def _set_scores(self, index: torch.Tensor, scores: torch.Tensor) -> None:
        if index.numel() > 1 and not bool((index[1:] > index[:-1]).all()):
            unique, inverse = torch.unique(index, return_inverse=True)
            if unique.numel() < index.numel():  # repeated indices: the last value wins
                position = torch.arange(index.numel())
                last = torch.full_like(unique, -1).scatter_reduce(0, inverse, position, "amax")
                index, scores = unique, scores[last]
        if self._cache_key is not None and index.numel() > self._cache_key[0] // 8:
            self._invalidate_episodes()  # a large rescore: recount the totals in one pass
        if self._cache_key is not None:
            # incremental update of the episode totals (indices past the cached length are not
            # in any episode yet; they count once the boundaries are rebuilt)
            inside = index < self._cache_key[0]
            episode = self._episode_of(index[inside])
            delta = scores[inside].double() - self._scores[index[inside]].double()
            self._totals.index_add_(0, episode, delta)
            if self._order is not None:
                self._dirty.append(episode)
        self._scores[index] = scores

    def update_priority(
        self,
        index: int | torch.Tensor,
        priority: float | torch.Tensor,
        *,
        storage: Storage | None = None,
    ) -> None:
        """Set the scores ``C(s_t)`` of the transitions at ``index``.

        Args:
            index (int or torch.Tensor): storage indices, any shape.
            priority (float or torch.Tensor): one finite, non-negative score per index (any
                shape with as many elements), or a single value for all.

        Raises:
            ValueError: a score is NaN, infinite or negative (nothing is updated then).

        Keyword Args:
            storage (Storage, optional): unused (part of the torchrl ``Sampler`` API).
        """
        index = self._as_index(index)
        priority = torch.as_tensor(priority).detach()
        if priority.numel() == 1:
            priority = priority.reshape(1).expand(index.numel())
        if priority.numel() != index.numel():
            raise ValueError(
                f"priority has {priority.numel()} elements (shape {tuple(priority.shape)}) but "
                f"index has {index.numel()}: pass one score per index."
            )
        priority = priority.reshape(-1).to(device="cpu", dtype=torch.float32)
        if not torch.isfinite(priority).all():
            bad = index[~torch.isfinite(priority)][:5].tolist()
            raise ValueError(
                f"priority contains NaN or inf values (at storage indices {bad}...); CAI scores "
                "must be finite: check the model and the observations (CAIScorer rejects "
                "non-finite observations). Nothing was updated."
            )
        if (priority < 0).any():
            low = float(priority.min())
            raise ValueError(
                f"priority contains negative values (down to {low:g}); CAI scores are "
                "divergences (>= 0): clamp rounding errors with scores.clamp_min(0) before "
                "update_priority. Nothing was updated."
            )
        self._set_scores(index, priority)

    def extend(self, index: torch.Tensor) -> None:
        """Mark freshly written slots unscored (called by the buffer on ``extend``).

        Args:
            index (torch.Tensor): the written storage indices.
        """
        index = self._as_index(index)
        self._scores[index] = 0.0
        self._invalidate_episodes()

    def add(self, index: int) -> None:
        """Mark a freshly written slot unscored (called by the buffer on ``add``).

        Args:
            index (int): the written storage index.
        """
        self.extend(index)

    def episode_priorities(self, storage: Storage) -> torch.Tensor:
        """The sampling probability ``P(i)`` of each stored episode, in storage order.

        Args:
            storage (Storage): the buffer's storage (``rb.storage``).

        Returns:
            torch.Tensor: float64 ``[num_episodes]``; episode 0 is the one holding index 0.
        """
        self._ensure_ranking(storage)
        probs = torch.empty_like(self._rank_weights)
        probs[self._order] = self._rank_weights / self._rank_weights.sum()
        return probs

    @property
    def scores(self) -> torch.Tensor:
        """The per-transition scores ``[max_capacity]`` (a read-only view; 0 = unscored)."""
        return self._scores.detach().clone()

    @property
    def default_priority(self) -> float:
        return 0.0

    def state_dict(self) -> dict[str, Any]:
        return {
            "scores": self._scores.clone(),
            "max_capacity": self._max_capacity,
            "end_key": self.end_key,
        }

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self._check_capacity(state_dict["max_capacity"])
        self._scores.copy_(state_dict["scores"])
        self._reset_caches()

    def _check_capacity(self, max_capacity: int) -> None:
        if max_capacity != self._max_capacity:
            raise ValueError(
                f"The saved sampler has max_capacity={max_capacity}, this one "
                f"{self._max_capacity}: build CAIPrioritizedSampler({max_capacity}) to load it."
            )

    def _empty(self) -> None:
        self._scores.zero_()
        self._reset_caches()

    def dumps(self, path) -> None:
        """Save the scores and metadata to the folder ``path`` (as ``PrioritizedSampler`` does).

        Args:
            path (str or Path): a folder; created if missing.
        """
        path = Path(path).absolute()
        path.mkdir(parents=True, exist_ok=True)
        mm = MemoryMappedTensor.empty(
            (self._max_capacity,), dtype=torch.float32, filename=path / "scores.memmap"
        )
        mm.copy_(self._scores)
        metadata = {
            "_max_capacity": self._max_capacity,
            "end_key": list(self.end_key) if isinstance(self.end_key, tuple) else self.end_key,
            "_schema_version": _SCHEMA_VERSION,
        }
        with open(path / "sampler_metadata.json", "w") as file:
            json.dump(metadata, file)

    def loads(self, path) -> None:
        """Load what :meth:`dumps` saved in ``path``.

        Args:
            path (str or Path): the folder given to :meth:`dumps`.
        """
        path = Path(path).absolute()
        with open(path / "sampler_metadata.json") as file:
            metadata = json.load(file)
        self._check_capacity(metadata["_max_capacity"])
        end_key = metadata["end_key"]
        self.end_key = unravel_key(tuple(end_key) if isinstance(end_key, list) else end_key)
        mm = MemoryMappedTensor.from_filename(
            shape=(self._max_capacity,), dtype=torch.float32, filename=path / "scores.memmap"
        )
        self._scores.copy_(mm)
        self._reset_caches()

    def __repr__(self) -> str:
        episodes = None if self._starts is None or self._cache_key is None else len(self._starts)
        return (
            f"{type(self).__name__}(max_capacity={self._max_capacity}, end_key={self.end_key!r}, "
            f"num_episodes={episodes})"
        )
