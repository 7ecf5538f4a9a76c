"""Object permanence for learned slots: keep a slot that vanished under an occluder.

A per-frame slot encoder loses an object as soon as something covers it. In MultiObjectRearrange
seen from the top, the gripper covers the puck it pushes, which then often has no present slot
(``benchmarks/slot_matching.py`` counts the matches by gripper-puck distance). SMORL's reward
(eq. 7, Zadaianchuk, Seitzer & Martius 2021, https://arxiv.org/abs/2011.14381) then finds no slot
matching the goal puck and gives ``r_no_goal``, its worst reward, on such pushing steps.
SMORL's SCALOR encoder is a tracker whose propagated objects live through such short
occlusions; this transform gives a per-frame encoder the same property, without learning.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Categorical, Composite, TensorSpec
from torchrl.envs import Transform

from torchrl_oc.utils.tensordict import set_child

__all__ = ["SlotPermanence"]


class SlotPermanence(Transform):
    """Hold each present slot that vanished, as it last was, for up to ``max_age`` steps.

    Reference: SMORL, https://arxiv.org/abs/2011.14381 (SCALOR's object propagation); for the
    need, ``benchmarks/slot_matching.py``.

    At each step, a slot present at ``t`` counts as still seen at ``t + 1`` if a present slot
    of ``t + 1`` lies within ``alpha`` of it in ``what`` (the match of eq. 7). A slot present at
    ``t`` and not seen at ``t + 1`` is copied, every field unchanged (``where``, ``what``,
    ``embedding``, ``mask``...), into a slot position that is not present at ``t + 1``, and
    marked present, with ``age`` one more than at ``t``. A held slot is dropped once its age
    would exceed ``max_age``, when it is seen again, or when no free position is left (held
    slots fill the free positions in slot order). Reset slots have age 0. The slots then carry
    ``age``: 0 for a slot seen in this frame.

    It goes after the slot encoder (e.g. :class:`SlotEncoderTransform`) and reads only the
    slots, so it works on any batch shape and number of slots.

    Keyword Args:
        alpha (float): ``what`` distance under which a slot is the same object (eq. 7's
            threshold; use the reward's). Defaults to 0.3.
        max_age (int): steps a vanished slot is held. Defaults to 20 (a rearrange sub-goal).
        slots_key (NestedKey): defaults to ``"slots"``.
        age_key (str): the entry added to the slots. Defaults to ``"age"``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> keep = SlotPermanence(alpha=0.3, max_age=2)
        >>> def slots(what, present):
        ...     where = torch.rand(3, 4)
        ...     return TensorDict({"what": torch.tensor(what), "where": where,
        ...                        "present": torch.tensor(present)}, [3])
        >>> red, green, none = [1.0, 0, 0], [0, 1.0, 0], [0, 0, 0]
        >>> td = TensorDict({"slots": slots([red, green, none], [True, True, False])}, [])
        >>> td["slots", "age"] = torch.zeros(3, dtype=torch.long)
        >>> # green vanished; the encoder's slot order changed too
        >>> nxt = TensorDict({"slots": slots([none, red, none], [False, True, False])}, [])
        >>> nxt = keep._step(td, nxt)
        >>> nxt["slots", "present"].tolist(), nxt["slots", "age"].tolist()
        ([True, True, False], [1, 0, 0])
        >>> torch.equal(nxt["slots", "where"][0], td["slots", "where"][1])  # green, as at t
        True
    """

    def __init__(
        self,
        *,
        alpha: float = 0.3,
        max_age: int = 20,
        slots_key: NestedKey = "slots",
        age_key: str = "age",
    ) -> None:
        if isinstance(max_age, bool) or not isinstance(max_age, int) or max_age < 1:
            raise ValueError(f"max_age must be a positive int, got {max_age!r}.")
        if not alpha > 0:
            raise ValueError(f"alpha must be > 0, got {alpha!r}.")
        super().__init__(in_keys=[slots_key], out_keys=[slots_key])
        self.alpha, self.max_age = float(alpha), max_age
        self.slots_key, self.age_key = slots_key, age_key

    def _slots(self, tensordict: TensorDictBase, where: str) -> TensorDictBase:
        slots = tensordict.get(self.slots_key, None)
        if slots is None:
            raise KeyError(
                f"SlotPermanence: {self.slots_key!r} not found in the {where} tensordict; put it "
                "after the slot encoder."
            )
        for key in ("what", "present"):
            if key not in slots.keys():
                raise KeyError(f"SlotPermanence: the slots have no {key!r} entry.")
        return slots

    def hold(self, prev: TensorDictBase, cur: TensorDictBase) -> TensorDictBase:
        """The slots of ``cur`` with the vanished slots of ``prev`` held (both ``[*B, K]``)."""
        age_prev = prev.get(self.age_key, None)
        if age_prev is None:
            age_prev = torch.zeros(prev.shape, dtype=torch.long, device=prev.device)
        cur = cur.exclude(self.age_key).clone()
        p_present, c_present = prev["present"].bool(), cur["present"].bool()
        dist = torch.cdist(prev["what"].float(), cur["what"].float())  # [*B, K, K]
        seen = ((dist < self.alpha) & c_present.unsqueeze(-2)).any(-1)
        lost = p_present & ~seen & (age_prev < self.max_age)
        free = ~c_present
        # the r-th lost slot goes to the r-th free position
        k = cur.shape[-1]
        ranks = torch.arange(k, device=cur.device)
        lost_rank = torch.where(lost, lost.long().cumsum(-1) - 1, -1)
        free_rank = torch.where(free, free.long().cumsum(-1) - 1, -2)
        lost_1h = (lost_rank.unsqueeze(-1) == ranks).float()  # [*B, K_prev, R]
        free_1h = (free_rank.unsqueeze(-1) == ranks).float()  # [*B, K_cur, R]
        source = free_1h @ lost_1h.transpose(-1, -2)  # [*B, K_cur, K_prev], one-hot rows
        held = source.sum(-1) > 0
        index = source.argmax(-1)  # [*B, K_cur]: the prev slot each held position copies
        nb = len(prev.shape) - 1
        for key in prev.keys(include_nested=False):
            if key in (self.age_key, "present") or key not in cur.keys():
                continue
            old, new = prev[key], cur[key]
            idx = index.reshape(*index.shape, *([1] * (old.dim() - nb - 1)))
            moved = old.gather(nb, idx.expand(*index.shape, *old.shape[nb + 1 :]))
            mask = held.reshape(*held.shape, *([1] * (new.dim() - held.dim())))
            cur.set(key, torch.where(mask, moved.to(new.dtype), new))
        cur.set("present", cur["present"] | held.to(cur["present"].dtype))
        age = (age_prev + 1).gather(nb, index)
        cur.set(self.age_key, torch.where(held, age, torch.zeros_like(age)))
        return cur

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        prev = self._slots(tensordict, "current")
        cur = self._slots(next_tensordict, "next")
        set_child(next_tensordict, self.slots_key, self.hold(prev, cur))
        return next_tensordict

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        slots = self._slots(tensordict_reset, "reset")
        age = slots.get(self.age_key, None)
        fresh = torch.zeros(slots.shape, dtype=torch.long, device=slots.device)
        reset = None
        if tensordict is not None and age is not None and len(slots.shape) > 1:
            keys = self.parent.reset_keys if self.parent is not None else ["_reset"]
            reset = tensordict.get(keys[0], None) if keys else None
        if reset is not None:  # a partial reset: the other entries keep their held slots
            reset = reset.reshape(*slots.shape[:-1], -1).any(-1, keepdim=True)
            fresh = torch.where(reset.to(age.device), fresh, age)
        slots.set(self.age_key, fresh)
        return tensordict_reset

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        raise RuntimeError(
            "SlotPermanence needs two consecutive steps; use it inside an env (TransformedEnv), "
            "or call hold(prev_slots, slots)."
        )

    def transform_observation_spec(self, observation_spec: TensorSpec) -> TensorSpec:
        spec = observation_spec[self.slots_key]
        if not isinstance(spec, Composite):
            raise ValueError(f"SlotPermanence: {self.slots_key!r} is not a slot tensordict spec.")
        spec[self.age_key] = Categorical(
            self.max_age + 1, spec.shape, dtype=torch.long, device=spec.device
        )
        return observation_spec

    def extra_repr(self) -> str:
        return f"alpha={self.alpha}, max_age={self.max_age}"
