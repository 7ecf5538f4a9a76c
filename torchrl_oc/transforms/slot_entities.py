"""Per-object entity states from learned slots, matched through time, for causal action influence.

Causal action influence (CAI; Seitzer, Schölkopf & Martius 2021, https://arxiv.org/abs/2106.03443)
models the next state of each entity ``p(s'_j | s, a)``; the thesis (5.5.2) notes that it applies
to learned object representations when those give per-object states that keep their identity
from ``t`` to ``t + 1``. A per-frame slot encoder (:class:`SlotEncoderTransform`) gives K slots
in an arbitrary order, background slots among them. :class:`SlotEntities` turns them into N
entity positions that follow one object each through an episode:

- the object slots of a frame (``present``: not the background when the encoder was built with
  ``background_spread``) are matched to the entities of the previous frame by ``what`` (greedy,
  nearest first, within ``alpha``: eq. 7's match of SMORL, https://arxiv.org/abs/2011.14381);
- an unmatched slot takes a free entity position (a new object);
- an entity whose object is not seen is held, as it was last seen, for up to ``max_age`` steps
  (as :class:`SlotPermanence` does for slots), then dropped. With ``occluded="follow"`` a held
  entity moves with the entity it vanished next to (its occluder, e.g. the gripper that covers
  a pushed puck seen from the top), at the offset it had when last seen.

The entity state is each slot's ``where`` (its first ``where_dims`` entries), optionally followed
by its ``what`` and its ``embedding``.
"""

from __future__ import annotations

import warnings
from typing import Literal

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Categorical, Composite, TensorSpec, Unbounded
from torchrl.envs.transforms import Transform

__all__ = ["SlotEntities", "entity_observation"]

#: flat per-entity layout written to ``observation_key``: these come before the state
ENTITY_FLAGS = ("present", "seen", "age")


def _tuple(key: NestedKey) -> tuple[str, ...]:
    return (key,) if isinstance(key, str) else tuple(key)


def entity_observation(
    state: torch.Tensor, present: torch.Tensor, age: torch.Tensor, max_age: int
) -> torch.Tensor:
    """The flat entity observation ``[*B, N * (3 + F)]`` that :class:`SlotEntities` writes.

    Per entity: ``present`` (0/1), ``seen`` (present with age 0), ``age / (max_age + 1)``, then
    the state ``[F]``; every feature of an entity that is not present is 0. The model of
    :class:`~torchrl_oc.modules.SlotTransitionModel` reads this layout (presence first).

    Examples:
        >>> import torch
        >>> state = torch.tensor([[0.5, -0.5], [0.2, 0.1]])
        >>> entity_observation(state, torch.tensor([True, False]), torch.tensor([1, 0]), 1)
        tensor([ 1.0000,  0.0000,  0.5000,  0.5000, -0.5000,  0.0000,  0.0000,  0.0000,
                 0.0000,  0.0000])
    """
    present_f = present.to(state.dtype).unsqueeze(-1)
    seen = (present & (age == 0)).to(state.dtype).unsqueeze(-1)
    scaled_age = age.to(state.dtype).unsqueeze(-1) / (max_age + 1)
    flat = torch.cat((present_f, seen, scaled_age, state), -1) * present_f
    return flat.reshape(*flat.shape[:-2], -1)


def _greedy_match(dist: torch.Tensor) -> torch.Tensor:
    """Nearest-first one-to-one matching. ``dist`` ``[M, N, K]`` (inf: not allowed) ->
    ``[M, N]`` the slot index matched to each entity, -1 for none."""
    m, n, k = dist.shape
    dist = dist.clone()
    assign = torch.full((m, n), -1, dtype=torch.long, device=dist.device)
    rows = torch.arange(m, device=dist.device)
    for _ in range(min(n, k)):
        value, flat = dist.reshape(m, -1).min(-1)
        ok = torch.isfinite(value)
        if not bool(ok.any()):
            break
        i, j = flat // k, flat % k
        r, i, j = rows[ok], i[ok], j[ok]
        assign[r, i] = j
        dist[r, i, :] = float("inf")
        dist[r, :, j] = float("inf")
    return assign


class SlotEntities(Transform):
    """Per-object entity states from :class:`SlotEncoderTransform` slots, with identities kept.

    Reference: causal action influence, https://arxiv.org/abs/2106.03443 (its per-entity model
    ``p(s'_j | s, a)``); the matching is SMORL's ``what`` match (eq. 7,
    https://arxiv.org/abs/2011.14381). See the module docstring for the rule.

    It reads a slot tensordict ``[*B, K]`` (``what``, ``where``, ``present``, optionally
    ``embedding``) and writes a tensordict ``out_key`` of batch shape ``[*B, N]``:

    ===========  ===================  ===========================================================
    key          shape, dtype         content
    ===========  ===================  ===========================================================
    ``state``    [*B, N, F] float32   ``where[..., :where_dims]`` (+ ``what``) (+ ``embedding``)
    ``what``     [*B, N, C] float32   the ``what`` the entity is matched by (as last seen)
    ``present``  [*B, N] bool         the entity is seen now, or held (``age <= max_age``)
    ``seen``     [*B, N] bool         seen in this frame (``present`` and ``age == 0``)
    ``age``      [*B, N] int64        steps since it was last seen (0 when seen or absent)
    ``slot``     [*B, N] int64        the slot index it came from in this frame, -1 if none
    ``anchor``   [*B, N] int64        ``occluded="follow"`` only: the entity a held one follows
                                      (-1: none; with ``anchor_key``, 0: the anchor point)
    ``offset``   [*B, N, P] float32   ``occluded="follow"`` only: its ``where`` offset to the
                                      anchor (P = ``min(where_dims, 2)``: x, y)
    ===========  ===================  ===========================================================

    and ``observation_key`` ``[*B, N * (3 + F)]``, the flat :func:`entity_observation` that a
    :class:`~torchrl_oc.modules.SlotTransitionModel` (and through it
    :class:`~torchrl_oc.cai.scorer.CAIScorer`) reads. Entity ``j`` of ``("next", out_key)`` is
    the same object as entity ``j`` of ``out_key``: a transition's targets are
    ``("next", out_key, "state") - (out_key, "state")`` for the entities seen at ``t + 1`` and
    present at ``t`` (:class:`~torchrl_oc.objectives.SlotTransitionLoss`).

    In an env (:class:`~torchrl.envs.TransformedEnv`) the entities of step ``t`` are read from
    the step's input tensordict, so the identities live in the data (they follow ``step_mdp``,
    batched envs and collectors); a reset starts new entities (only for the entries selected by
    ``"_reset"`` in a batched env). ``forward`` (or calling the transform) processes trajectories
    ``[*B, T]`` offline, time being the last batch dimension, restarting after each
    ``("next", "done")``; with ``("next", slots_key)`` in the data it also writes
    ``("next", out_key)``.

    **Re-identification check.** Every object slot seen after the first frame of an episode
    either re-identifies an entity (within ``alpha``) or starts a new one. :attr:`reid_rate` is
    the share of the first kind since construction (or :meth:`reset_reid_stats`). Objects that
    stay in the scene re-identify almost always with a slot model that matches across time,
    and rarely with one that does not (``benchmarks/influence_detection_slots.py`` measures
    both: ``reid_rate_held_out`` for the committed encoder, ``reid_rate_broken_encoder`` for
    an untrained one); when the rate falls below
    ``min_reid_rate`` once ``reid_check_after`` slots are counted, a ``UserWarning`` (or, with
    ``on_low_reid="raise"``, a ``RuntimeError``) names the rate: entity identities, and any CAI
    score computed on them, would then be meaningless.

    Keyword Args:
        num_entities (int, optional): N. Defaults to the number of slots K. More object slots
            than free positions in a frame: the extra ones are dropped (and counted as not
            re-identified).
        alpha (float): ``what`` distance under which a slot is the same object. Defaults to 0.3.
        max_age (int): steps an unseen entity is held. Defaults to 0 (never held).
        occluded (str): what a held entity's state does: ``"hold"`` (stays as last seen) or
            ``"follow"`` (its x, y move with the nearest entity seen in both frames when it
            vanished, within ``follow_radius``: an object hidden under the gripper moves with
            it). The model then sees where an occluded puck is pushed; with
            :class:`~torchrl_oc.objectives.SlotTransitionLoss` keyed on ``("next", "entities",
            "present")`` it also learns from those steps. Defaults to ``"hold"``.
        follow_radius (float): largest ``where`` distance (x, y) to the occluder. Defaults to
            0.3 (``where`` spans [-1, 1] over the image).
        anchor_key (NestedKey, optional): with ``occluded="follow"``, a point ``[*B, 2]`` in
            ``where`` coordinates that held entities follow instead of the nearest entity: an
            entity that vanishes within ``follow_radius`` of the point moves with it, at the
            offset it had when last seen. For example the gripper's image position from the
            robot's own sensing (``MultiObjectRearrangeEnv(hand_where=True)``): a puck that
            disappears under the gripper is pushed by it, while one hidden by the arm above
            it, away from the gripper, stays where it was. Read from the step's input and
            output (``("next", anchor_key)`` offline). Defaults to ``None``.
        where_dims (int): leading entries of ``where`` in the state (2: the centroid ``(x, y)``;
            4 adds the spreads). Defaults to 2.
        include_what (bool): append ``what`` to the state. Defaults to ``False``.
        include_embedding (bool): append the slot ``embedding``. Defaults to ``False``.
        min_reid_rate (float): see above. Defaults to 0.9.
        reid_check_after (int): slots to count before checking. Defaults to 200.
        on_low_reid (str): ``"warn"`` (default) or ``"raise"``.
        slots_key (NestedKey): defaults to ``"slots"``.
        out_key (NestedKey): defaults to ``"entities"``.
        observation_key (NestedKey, optional): the flat observation; ``None`` skips it. Defaults
            to ``"entity_observation"``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> def slots(what, xy, present):
        ...     return TensorDict({"what": torch.tensor(what), "present": torch.tensor(present),
        ...                        "where": torch.tensor(xy)}, [3])
        >>> red, green, grey = [0.9, 0.1, 0.1], [0.1, 0.8, 0.1], [0.5, 0.5, 0.5]
        >>> t0 = slots([red, green, grey], [[0.1, 0.2], [0.3, 0.4], [0.0, 0.0]], [True, True, False])
        >>> t1 = slots([grey, green, red], [[0.0, 0.0], [0.3, 0.5], [0.1, 0.2]], [False, True, True])
        >>> traj = TensorDict({"slots": torch.stack([t0, t1])}, [2])
        >>> out = SlotEntities(num_entities=3)(traj)
        >>> out["entities", "slot"].tolist()  # entity 0 is the red slot in both frames
        [[0, 1, -1], [2, 1, -1]]
        >>> out["entities", "state"][1, 1].tolist()
        [0.30000001192092896, 0.5]
        >>> out["entity_observation"].shape
        torch.Size([2, 15])
    """

    def __init__(
        self,
        *,
        num_entities: int | None = None,
        alpha: float = 0.3,
        max_age: int = 0,
        occluded: Literal["hold", "follow"] = "hold",
        follow_radius: float = 0.3,
        anchor_key: NestedKey | None = None,
        where_dims: int = 2,
        include_what: bool = False,
        include_embedding: bool = False,
        min_reid_rate: float = 0.9,
        reid_check_after: int = 200,
        on_low_reid: Literal["warn", "raise"] = "warn",
        slots_key: NestedKey = "slots",
        out_key: NestedKey = "entities",
        observation_key: NestedKey | None = "entity_observation",
    ) -> None:
        if num_entities is not None and (
            isinstance(num_entities, bool) or not isinstance(num_entities, int) or num_entities < 1
        ):
            raise ValueError(f"num_entities must be a positive int or None, got {num_entities!r}.")
        if isinstance(max_age, bool) or not isinstance(max_age, int) or max_age < 0:
            raise ValueError(f"max_age must be an int >= 0, got {max_age!r}.")
        if not alpha > 0:
            raise ValueError(f"alpha must be > 0, got {alpha!r}.")
        if occluded not in ("hold", "follow"):
            raise ValueError(f"occluded must be 'hold' or 'follow', got {occluded!r}.")
        if not follow_radius > 0:
            raise ValueError(f"follow_radius must be > 0, got {follow_radius!r}.")
        if occluded == "follow" and max_age == 0:
            raise ValueError(
                "occluded='follow' moves held entities, but max_age=0 holds none: set max_age "
                "to the steps an occluded object may stay hidden."
            )
        if anchor_key is not None and (occluded != "follow" or where_dims < 2):
            raise ValueError(
                f"anchor_key={anchor_key!r} is the point that occluded entities follow: it needs "
                f"occluded='follow' and where_dims >= 2 (x, y), got occluded={occluded!r}, "
                f"where_dims={where_dims}."
            )
        if where_dims not in (1, 2, 3, 4):
            raise ValueError(
                f"where_dims must be 1..4 (of where's x, y, sx, sy), got {where_dims}."
            )
        if not 0.0 <= min_reid_rate <= 1.0:
            raise ValueError(f"min_reid_rate must be in [0, 1], got {min_reid_rate!r}.")
        if on_low_reid not in ("warn", "raise"):
            raise ValueError(f"on_low_reid must be 'warn' or 'raise', got {on_low_reid!r}.")
        out = [out_key] + ([observation_key] if observation_key is not None else [])
        super().__init__(in_keys=[slots_key], out_keys=out)
        self.num_entities = num_entities
        self.alpha, self.max_age, self.where_dims = float(alpha), max_age, where_dims
        self.occluded, self.follow_radius = occluded, float(follow_radius)
        self.anchor_key = anchor_key
        self.include_what, self.include_embedding = include_what, include_embedding
        self.min_reid_rate, self.reid_check_after = float(min_reid_rate), int(reid_check_after)
        self.on_low_reid = on_low_reid
        self.slots_key, self.out_key, self.observation_key = slots_key, out_key, observation_key
        self.reset_reid_stats()

    # -- re-identification statistics -----------------------------------------------------
    def reset_reid_stats(self) -> None:
        """Forget the re-identification counts (and re-arm the warning)."""
        self.reid_matched, self.reid_total, self._warned = 0, 0, False

    @property
    def reid_rate(self) -> float | None:
        """Share of object slots (after an episode's first frame) that re-identified an entity."""
        return self.reid_matched / self.reid_total if self.reid_total else None

    def _count(self, matched: int, total: int) -> None:
        self.reid_matched += matched
        self.reid_total += total
        rate = self.reid_rate
        if self.reid_total < self.reid_check_after or rate is None or rate >= self.min_reid_rate:
            return
        msg = (
            f"SlotEntities: only {rate:.1%} of {self.reid_total} object slots re-identified an "
            f"entity of the previous frame (what within alpha={self.alpha}; min_reid_rate="
            f"{self.min_reid_rate}). The slot model's slots do not keep their identity across "
            "time, so entity states (and CAI scores on them) are not per-object: use a slot "
            "model whose what re-identifies objects (SlotEncoderTransform with what_masks="
            "'hard'), a larger alpha, or max_age to hold occluded objects."
        )
        if self.on_low_reid == "raise":
            raise RuntimeError(msg)
        if not self._warned:
            self._warned = True
            warnings.warn(msg, UserWarning, stacklevel=3)

    # -- the tracking step ----------------------------------------------------------------
    def _slots(self, tensordict: TensorDictBase, where: str) -> TensorDictBase:
        slots = tensordict.get(self.slots_key, None)
        if slots is None:
            raise KeyError(
                f"SlotEntities: {self.slots_key!r} not found in the {where} tensordict; put it "
                "after the slot encoder (SlotEncoderTransform)."
            )
        need = ["what", "where", "present"] + (["embedding"] if self.include_embedding else [])
        missing = [k for k in need if k not in slots.keys()]
        if missing:
            raise KeyError(f"SlotEntities: the slots have no {missing} entries.")
        if slots["where"].shape[-1] < self.where_dims:
            raise ValueError(
                f"SlotEntities: where has {slots['where'].shape[-1]} entries, fewer than "
                f"where_dims={self.where_dims}."
            )
        return slots

    def _state(self, slots: TensorDictBase) -> torch.Tensor:
        parts = [slots["where"][..., : self.where_dims].float()]
        if self.include_what:
            parts.append(slots["what"].float())
        if self.include_embedding:
            parts.append(slots["embedding"].float())
        return torch.cat(parts, -1)

    def _n(self, k: int) -> int:
        return self.num_entities if self.num_entities is not None else k

    def _anchor(self, tensordict: TensorDictBase, where: str) -> torch.Tensor | None:
        if self.anchor_key is None:
            return None
        point = tensordict.get(self.anchor_key, None)
        if point is None:
            raise KeyError(
                f"SlotEntities: anchor_key {self.anchor_key!r} not found in the {where} "
                "tensordict; write the anchor point there (e.g. MultiObjectRearrangeEnv("
                "hand_where=True)) or build SlotEntities without anchor_key."
            )
        return point

    def track(
        self,
        prev: TensorDictBase | None,
        slots: TensorDictBase,
        anchor_prev: torch.Tensor | None = None,
        anchor_now: torch.Tensor | None = None,
    ) -> TensorDictBase:
        """The entities ``[*B, N]`` of ``slots`` ``[*B, K]``, continuing ``prev`` (``None``:
        new entities, as at a reset). Counts re-identification when ``prev`` is given. With
        ``anchor_key``, ``anchor_prev`` / ``anchor_now`` ``[*B, 2]`` are the anchor point in the
        frames of ``prev`` and ``slots``."""
        batch, k = slots.shape[:-1], slots.shape[-1]
        n = self._n(k)
        what = slots["what"].float().reshape(-1, k, slots["what"].shape[-1])
        state = self._state(slots).reshape(-1, k, self.state_dim_of(slots))
        present = slots["present"].bool().reshape(-1, k)
        m, device = what.shape[0], what.device
        c, f = what.shape[-1], state.shape[-1]
        if prev is None:
            p_what = what.new_zeros(m, n, c)
            p_state = state.new_zeros(m, n, f)
            p_present = torch.zeros(m, n, dtype=torch.bool, device=device)
            p_age = torch.zeros(m, n, dtype=torch.long, device=device)
            p_anchor = torch.full((m, n), -1, dtype=torch.long, device=device)
        else:
            if prev.shape[-1] != n:
                raise ValueError(
                    f"SlotEntities: the previous entities have {prev.shape[-1]} positions, "
                    f"expected num_entities={n}."
                )
            p_what = prev["what"].float().reshape(m, n, c)
            p_state = prev["state"].float().reshape(m, n, f)
            p_present = prev["present"].bool().reshape(m, n)
            p_age = prev["age"].reshape(m, n)
            if self.occluded == "follow":
                p_anchor = prev["anchor"].reshape(m, n)
                p_offset = prev["offset"].float().reshape(m, n, -1)
        dist = torch.cdist(p_what, what)  # [M, N, K]
        allowed = p_present.unsqueeze(-1) & present.unsqueeze(-2) & (dist < self.alpha)
        assign = _greedy_match(torch.where(allowed, dist, torch.full_like(dist, float("inf"))))
        matched = assign >= 0  # [M, N]
        slot_used = torch.zeros(m, k + 1, dtype=torch.bool, device=device)
        slot_used.scatter_(1, torch.where(matched, assign, k), True)
        new = present & ~slot_used[:, :k]  # object slots that start an entity
        held = p_present & ~matched & (p_age < self.max_age)
        free = ~(matched | held)
        # the r-th new slot takes the r-th free position
        new_rank = torch.where(new, new.long().cumsum(-1) - 1, -1)  # [M, K]
        free_rank = torch.where(free, free.long().cumsum(-1) - 1, -2)  # [M, N]
        take = free_rank.unsqueeze(-1) == new_rank.unsqueeze(-2)  # [M, N, K]
        took = take.any(-1)
        source = torch.where(matched, assign, torch.where(took, take.long().argmax(-1), -1))
        from_slot = source >= 0
        idx = source.clamp_min(0)
        s_what = what.gather(1, idx.unsqueeze(-1).expand(m, n, c))
        s_state = state.gather(1, idx.unsqueeze(-1).expand(m, n, f))
        out_present = from_slot | held
        out_what = torch.where(from_slot.unsqueeze(-1), s_what, p_what)
        out_state = torch.where(from_slot.unsqueeze(-1), s_state, p_state)
        keep = out_present.unsqueeze(-1)
        out_what, out_state = out_what * keep, out_state * keep
        out_age = torch.where(held, p_age + 1, torch.zeros_like(p_age))
        follow = {}
        if self.occluded == "follow":
            if prev is None:
                p_offset = state.new_zeros(m, n, min(self.where_dims, 2))
            if self.anchor_key is None:
                out_state, follow = self._follow(
                    p_state, p_present, p_age, p_anchor, p_offset, matched, held, out_state
                )
            elif prev is None:  # nothing is held at a reset
                follow = {"anchor": p_anchor, "offset": p_offset}
            else:
                if anchor_prev is None or anchor_now is None:
                    raise ValueError(
                        "SlotEntities(anchor_key=...).track needs the anchor point of both frames "
                        "(anchor_prev, anchor_now)."
                    )
                a_prev, a_now = (
                    a.float().reshape(m, 2).to(device) for a in (anchor_prev, anchor_now)
                )
                out_state, follow = self._follow_point(
                    p_state, p_age, p_anchor, p_offset, held, out_state, a_prev, a_now
                )
        if prev is not None and m:
            seen_prev = int(present.sum())
            self._count(int(matched.sum()), seen_prev)
        out = TensorDict(
            {
                "state": out_state.reshape(*batch, n, f),
                "what": out_what.reshape(*batch, n, c),
                "present": out_present.reshape(*batch, n),
                "seen": from_slot.reshape(*batch, n),
                "age": out_age.reshape(*batch, n),
                "slot": source.reshape(*batch, n),
                **{k: v.reshape(*batch, n, *v.shape[2:]) for k, v in follow.items()},
            },
            batch_size=[*batch, n],
            device=slots.device,
        )
        return out

    def _follow(self, p_state, p_present, p_age, p_anchor, p_offset, matched, held, out_state):
        """Move held entities with their anchor (``occluded="follow"``); all ``[M, N, ...]``."""
        m, n = matched.shape
        pos = p_offset.shape[-1]
        # an entity that vanished now follows the nearest entity seen then and re-identified now
        vanished = held & (p_age == 0)
        candidate = p_present & (p_age == 0) & matched  # [M, N]
        gap = torch.cdist(p_state[..., :pos], p_state[..., :pos])  # [M, N (held), N (anchor)]
        eye = torch.eye(n, dtype=torch.bool, device=gap.device)
        ok = candidate.unsqueeze(-2) & ~eye & (gap <= self.follow_radius)
        gap = torch.where(ok, gap, torch.full_like(gap, float("inf")))
        nearest_gap, nearest = gap.min(-1)
        found = vanished & torch.isfinite(nearest_gap)
        rows = torch.arange(m, device=gap.device).unsqueeze(-1)
        new_offset = p_state[..., :pos] - p_state[rows, nearest, :pos]
        anchor = torch.where(found, nearest, torch.where(held & (p_age > 0), p_anchor, -1))
        offset = torch.where(found.unsqueeze(-1), new_offset, p_offset)
        offset = offset * held.unsqueeze(-1)
        # follow only an anchor that is the same object now (re-identified, not a new one)
        a = anchor.clamp_min(0)
        live = held & (anchor >= 0) & matched.gather(1, a)
        moved = out_state[rows, a, :pos] + offset
        out_state = out_state.clone()
        out_state[..., :pos] = torch.where(live.unsqueeze(-1), moved, out_state[..., :pos])
        return out_state, {"anchor": anchor, "offset": offset}

    def _follow_point(self, p_state, p_age, p_anchor, p_offset, held, out_state, a_prev, a_now):
        """Move held entities with the anchor point (``anchor_key``); ``a_*`` are ``[M, 2]``."""
        xy = p_state[..., :2]
        vanished = held & (p_age == 0)
        gap = (xy - a_prev.unsqueeze(-2)).norm(dim=-1)  # [M, N]
        found = vanished & (gap <= self.follow_radius)
        anchor = torch.where(
            found, torch.zeros_like(p_anchor), torch.where(held & (p_age > 0), p_anchor, -1)
        )
        offset = torch.where(found.unsqueeze(-1), xy - a_prev.unsqueeze(-2), p_offset)
        offset = offset * held.unsqueeze(-1)
        live = held & (anchor >= 0)
        out_state = out_state.clone()
        moved = a_now.unsqueeze(-2) + offset
        out_state[..., :2] = torch.where(live.unsqueeze(-1), moved, out_state[..., :2])
        return out_state, {"anchor": anchor, "offset": offset}

    def state_dim_of(self, slots: TensorDictBase) -> int:
        """F, the entity state size, for these slots."""
        f = self.where_dims
        if self.include_what:
            f += slots["what"].shape[-1]
        if self.include_embedding:
            f += slots["embedding"].shape[-1]
        return f

    def _write(self, td: TensorDictBase, entities: TensorDictBase, prefix=()) -> None:
        if td._has_names():  # e.g. rollouts, named [..., "time"]
            entities.names = [*td.names, None]
        td.set((*prefix, *_tuple(self.out_key)), entities)
        if self.observation_key is not None:
            obs = entity_observation(
                entities["state"], entities["present"], entities["age"], self.max_age
            )
            td.set((*prefix, *_tuple(self.observation_key)), obs)

    # -- env plumbing ---------------------------------------------------------------------
    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        prev = tensordict.get(self.out_key, None)
        slots = self._slots(next_tensordict, "next")
        anchors = (None, None)
        if prev is not None:
            anchors = (self._anchor(tensordict, "input"), self._anchor(next_tensordict, "next"))
        self._write(next_tensordict, self.track(prev, slots, *anchors))
        return next_tensordict

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        slots = self._slots(tensordict_reset, "reset")
        fresh = self.track(None, slots)
        prev = tensordict.get(self.out_key, None) if tensordict is not None else None
        reset = None
        if prev is not None and len(slots.shape) > 1:
            keys = self.parent.reset_keys if self.parent is not None else ["_reset"]
            reset = tensordict.get(keys[0], None) if keys else None
        if reset is not None and prev.shape == fresh.shape:  # partial reset: keep the others
            reset = reset.reshape(*slots.shape[:-1], -1).any(-1)
            fresh = _where(reset, fresh, prev.to(fresh.device))
        self._write(tensordict_reset, fresh)
        return tensordict_reset

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Track trajectories ``[*B, T]`` (time last), restarting after ``("next", "done")``."""
        if tensordict.batch_dims < 1:
            raise ValueError(
                "SlotEntities.forward tracks trajectories [*B, T] (time is the last batch dim); "
                "got a tensordict without batch dims. Add the time dim (td.unsqueeze(-1))."
            )
        slots = self._slots(tensordict, "input")
        next_slots = tensordict.get(("next", *_tuple(self.slots_key)), None)
        done = tensordict.get(("next", "done"), None)
        anchor = self._anchor(tensordict, "input")
        next_anchor = None
        if anchor is not None and next_slots is not None:
            next_anchor = self._anchor(tensordict.get("next"), "next")

        def point(a, t):
            return None if a is None else a[..., t, :]

        roots: list[TensorDictBase] = []
        nexts: list[TensorDictBase] = []
        for t in range(tensordict.shape[-1]):
            slots_t = slots[..., t, :]
            if t == 0:
                ent = self.track(None, slots_t)
            else:
                carried = (
                    nexts[-1]
                    if nexts
                    else self.track(roots[-1], slots_t, point(anchor, t - 1), point(anchor, t))
                )
                ent = carried
                if done is not None:
                    restart = done[..., t - 1, :].reshape(*carried.shape[:-1], -1).any(-1)
                    if bool(restart.any()):
                        ent = _where(restart, self.track(None, slots_t), carried)
            roots.append(ent)
            if next_slots is not None:
                nexts.append(
                    self.track(ent, next_slots[..., t, :], point(anchor, t), point(next_anchor, t))
                )
        dim = tensordict.batch_dims - 1
        self._write(tensordict, torch.stack(roots, dim))
        if nexts:
            self._write(tensordict, torch.stack(nexts, dim), prefix=("next",))
        return tensordict

    # -- specs ----------------------------------------------------------------------------
    def transform_observation_spec(self, observation_spec: TensorSpec) -> TensorSpec:
        try:
            spec = observation_spec[self.slots_key]
        except KeyError:
            raise KeyError(
                f"SlotEntities: {self.slots_key!r} is not in the observation spec; put it after "
                "the slot encoder."
            ) from None
        if not isinstance(spec, Composite):
            raise ValueError(f"SlotEntities: {self.slots_key!r} is not a slot tensordict spec.")
        if self.anchor_key is not None and observation_spec.get(self.anchor_key, None) is None:
            raise KeyError(
                f"SlotEntities: anchor_key {self.anchor_key!r} is not in the observation spec; "
                "the env must write the anchor point (e.g. MultiObjectRearrangeEnv("
                "hand_where=True))."
            )
        batch, k = tuple(spec.shape[:-1]), spec.shape[-1]
        n, device = self._n(k), spec.device
        c = spec["what"].shape[-1]
        f = self.where_dims + (c if self.include_what else 0)
        if self.include_embedding:
            f += spec["embedding"].shape[-1]
        shape = (*batch, n)
        observation_spec[self.out_key] = Composite(
            state=Unbounded((*shape, f), device=device),
            what=Unbounded((*shape, c), device=device),
            present=Categorical(2, shape, dtype=torch.bool, device=device),
            seen=Categorical(2, shape, dtype=torch.bool, device=device),
            age=Unbounded(shape, dtype=torch.long, device=device),
            slot=Unbounded(shape, dtype=torch.long, device=device),
            shape=shape,
            device=device,
        )
        if self.occluded == "follow":
            entities = observation_spec[self.out_key]
            entities["anchor"] = Unbounded(shape, dtype=torch.long, device=device)
            entities["offset"] = Unbounded((*shape, min(self.where_dims, 2)), device=device)
        if self.observation_key is not None:
            observation_spec[self.observation_key] = Unbounded(
                (*batch, n * (len(ENTITY_FLAGS) + f)), device=device
            )
        return observation_spec

    def extra_repr(self) -> str:
        return (
            f"num_entities={self.num_entities}, alpha={self.alpha}, max_age={self.max_age}, "
            f"occluded={self.occluded!r}, anchor_key={self.anchor_key!r}, "
            f"where_dims={self.where_dims}"
        )


def _where(cond: torch.Tensor, a: TensorDictBase, b: TensorDictBase) -> TensorDictBase:
    """Entry-wise ``a if cond else b`` for entity tensordicts ``[*B, N]``, ``cond`` ``[*B]``."""
    out = b.clone()
    for key in a.keys():
        x, y = a[key], b[key]
        c = cond.reshape(*cond.shape, *([1] * (x.dim() - cond.dim())))
        out.set(key, torch.where(c.to(x.device), x, y))
    return out
