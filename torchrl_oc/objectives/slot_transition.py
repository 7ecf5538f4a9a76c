"""Masked maximum-likelihood loss for a transition model over a set of entities (slots)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey

from torchrl_oc.objectives.transition import TransitionModelLoss

__all__ = ["SlotTransitionLoss"]


class SlotTransitionLoss(TransitionModelLoss):
    """Gaussian NLL of each entity's state change, over the entities known at ``t`` and ``t+1``.

    A :class:`~torchrl_oc.objectives.TransitionModelLoss` (the same arguments and NLL) over a
    set of entities. Trains the per-entity density ``p(s'_j | s, a)`` of causal action
    influence (Seitzer, Schölkopf & Martius 2021, https://arxiv.org/abs/2106.03443) when the
    entities are learned
    slots (:class:`~torchrl_oc.transforms.SlotEntities`) and the model predicts all of them at
    once (:class:`~torchrl_oc.modules.SlotTransitionModel`, ``loc`` / ``scale``
    ``[*B, N, D]``). The target of entity j is ``(next_state - state)[..., :D] * target_scale``;
    an entity counts only where it is present at ``t`` (``present``) and seen at ``t + 1``
    (``next_seen``): the state of an absent entity is undefined, and a held one (not seen,
    kept as last seen) has no real next position. The NLL
    (:func:`torch.nn.functional.gaussian_nll_loss`, ``full=True``) is summed over D;
    ``reduction="mean"`` averages it over the counted entities, ``"sum"`` sums it,
    ``"none"`` returns ``[*B, N]`` with 0 where not counted. The input is not modified.

    Args:
        model (TensorDictModuleBase): writes ``loc`` / ``scale`` ``[*B, N, D]`` from its in-keys.

    Keyword Args:
        target_scale (float): factor on the state change. Defaults to 1.
        reduction (str): ``"mean"`` (default), ``"sum"`` or ``"none"``.
        eps (float, optional): variance floor. Defaults to the model's ``min_var`` or 1e-8.

    Returns (forward):
        TensorDict: ``loss_transition`` and ``num_entities`` (how many entity transitions
        counted).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_oc.modules import SlotTransitionModel
        >>> model = SlotTransitionModel(3, 5, 2, 2, num_cells=16, depth=1)
        >>> loss_fn = SlotTransitionLoss(model, target_scale=10.0)
        >>> present = torch.tensor([[True, True, False]]).expand(16, 3)
        >>> batch = TensorDict({
        ...     "entity_observation": torch.rand(16, 15), "action": torch.rand(16, 2),
        ...     "entities": {"state": torch.rand(16, 3, 2), "present": present},
        ...     "next": {"entities": {"state": torch.rand(16, 3, 2), "seen": present}},
        ... }, [16])
        >>> out = loss_fn(batch)
        >>> out["loss_transition"].backward()
        >>> int(out["num_entities"])
        32
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable tensordict keys.

        Attributes:
            state (NestedKey): entity states ``[*B, N, F]`` at t. Defaults to
                ``("entities", "state")``.
            next_state (NestedKey): at t+1. Defaults to ``("next", "entities", "state")``.
            present (NestedKey): ``[*B, N]`` at t. Defaults to ``("entities", "present")``.
            next_seen (NestedKey): ``[*B, N]`` at t+1. Defaults to
                ``("next", "entities", "seen")``.
            loc (NestedKey): the model's mean. Defaults to ``"loc"``.
            scale (NestedKey): the model's standard deviation. Defaults to ``"scale"``.
        """

        state: NestedKey = ("entities", "state")
        next_state: NestedKey = ("next", "entities", "state")
        present: NestedKey = ("entities", "present")
        next_seen: NestedKey = ("next", "entities", "seen")
        loc: NestedKey = "loc"
        scale: NestedKey = "scale"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    out_keys = ["loss_transition", "num_entities"]

    @property
    def in_keys(self) -> list[NestedKey]:
        k = self.tensor_keys
        keys = [*self.transition_model.in_keys, k.state, k.next_state, k.present, k.next_seen]
        return list(dict.fromkeys(keys))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """``loss_transition`` over the counted entity transitions of a batch ``[*B]``."""
        k = self.tensor_keys
        out = self.transition_model(tensordict.select(*self.transition_model.in_keys, strict=True))
        loc, scale = out.get(k.loc), out.get(k.scale)
        d = loc.shape[-1]
        state, next_state = tensordict.get(k.state), tensordict.get(k.next_state)
        if state.shape[-1] < d or state.shape[:-1] != loc.shape[:-1]:
            raise ValueError(
                f"The model predicts {tuple(loc.shape)} but the entity states have shape "
                f"{tuple(state.shape)}: need [*B, N, F] with the same N and F >= {d} (the "
                "target is the first target_dim state features)."
            )
        target = (next_state[..., :d] - state[..., :d]) * self.target_scale
        mask = tensordict.get(k.present).bool() & tensordict.get(k.next_seen).bool()
        nll = self._nll(loc, scale, target)
        nll = torch.where(mask, nll, torch.zeros_like(nll))
        count = mask.sum()
        if self.reduction == "mean":
            loss = nll.sum() / count.clamp_min(1)
        elif self.reduction == "sum":
            loss = nll.sum()
        else:
            loss = nll
        return TensorDict({"loss_transition": loss, "num_entities": count}, batch_size=[])

    def extra_repr(self) -> str:
        return f"target_scale={self.target_scale}, reduction={self.reduction!r}"
