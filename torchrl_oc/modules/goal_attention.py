"""Goal-conditioned attention over a set of slots: the SMORL policy and critic bodies.

SMORL (Zadaianchuk, Seitzer & Martius, "Self-supervised Visual Reinforcement Learning with
Object-centric Representations", ICLR 2021, https://arxiv.org/abs/2011.14381; thesis ch. 4)
conditions its policy on a goal *slot* ``z_g`` and a set of observed slots ``Z``: the goal
gives the attention query, the slots the keys and values, ``A = softmax(z_g W_q (Z W_k)^T /
sqrt(d)) Z W_v`` (multi-head, absent slots masked out), and an MLP reads ``[A, z_g]``. The
critic has the same structure with the action fed to its MLP. The attention is a weighted sum
over slots without any position code, so the output does not depend on the slot order and the
number of slots may change between training and inference.

:class:`GoalConditionedAttention` is the plain ``nn.Module``; :class:`SlotGoalNetwork` wraps it
with an MLP as a TensorDict module reading ``("slots", ...)`` and ``("goal", ...)``, and
:class:`SlotGoalActor` (deterministic, for DDPG / TD3), :func:`make_slot_goal_sac_actor`
(``ProbabilisticActor`` + ``TanhNormal``, for SAC) and :class:`SlotGoalCritic` (Q(slots, goal,
action)) are the networks torchrl's ``SACLoss``, ``TD3Loss`` and ``DDPGLoss`` take unchanged.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import NormalParamExtractor, TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import nn
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal

__all__ = [
    "ConcatenatedSlots",
    "GoalConditionedAttention",
    "SlotGoalActor",
    "SlotGoalCritic",
    "SlotGoalNetwork",
    "make_slot_goal_sac_actor",
    "normal_param_extractor",
]

DEFAULT_SLOT_KEYS: tuple[NestedKey, ...] = (("slots", "what"), ("slots", "where"))
DEFAULT_GOAL_KEYS: tuple[NestedKey, ...] = (("goal", "what"), ("goal", "where"))


def _check_positive_int(name: str, value, *, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{name} must be an int >= {minimum}, got {value!r}.")
    return value


class GoalConditionedAttention(nn.Module):
    """Multi-head attention from a goal slot (and learned queries) over a set of slots.

    Reference: Zadaianchuk, Seitzer & Martius, "Self-supervised Visual Reinforcement Learning
    with Object-centric Representations", ICLR 2021, https://arxiv.org/abs/2011.14381 (sec. 3.2).

    Queries are ``goal W_q`` and ``num_learned_queries`` input-independent vectors (init std
    0.02); keys and values are ``slots W_k`` and ``slots W_v``; ``num_heads`` heads of
    ``head_dim``. Slots with ``present == False`` get zero weight; a sample without any present
    slot attends to nothing (zeros). The output is the concatenation of the attention result of
    every query and the goal itself: ``out_features = (1 + num_learned_queries) * num_heads *
    head_dim + goal_dim``. No position code: permuting the slots leaves the output unchanged, and
    any number of slots works.

    Args:
        slot_dim (int): feature size D of a slot.

    Keyword Args:
        goal_dim (int, optional): size of the goal slot; defaults to ``slot_dim`` (the goal is a
            slot of the same space).
        num_heads (int): attention heads. Defaults to 3.
        head_dim (int): key / query / value size per head. Defaults to 16.
        num_learned_queries (int): extra input-independent queries. Defaults to 0.
        query_init_std (float): init std of the learned queries. Defaults to 0.02.

    Examples:
        >>> import torch
        >>> att = GoalConditionedAttention(7, num_heads=3, head_dim=8, num_learned_queries=1)
        >>> slots, goal = torch.randn(5, 4, 7), torch.randn(5, 7)
        >>> present = torch.ones(5, 4, dtype=torch.bool)
        >>> out = att(slots, goal, present)
        >>> out.shape, att.out_features
        (torch.Size([5, 55]), 55)
        >>> perm = torch.randperm(4)
        >>> torch.allclose(att(slots[:, perm], goal, present[:, perm]), out, atol=1e-6)
        True
    """

    def __init__(
        self,
        slot_dim: int,
        *,
        goal_dim: int | None = None,
        num_heads: int = 3,
        head_dim: int = 16,
        num_learned_queries: int = 0,
        query_init_std: float = 0.02,
    ) -> None:
        super().__init__()
        self.slot_dim = _check_positive_int("slot_dim", slot_dim)
        self.goal_dim = _check_positive_int("goal_dim", slot_dim if goal_dim is None else goal_dim)
        self.num_heads = _check_positive_int("num_heads", num_heads)
        self.head_dim = _check_positive_int("head_dim", head_dim)
        self.num_learned_queries = _check_positive_int(
            "num_learned_queries", num_learned_queries, minimum=0
        )
        embed = num_heads * head_dim
        self.q_proj = nn.Linear(self.goal_dim, embed)
        self.k_proj = nn.Linear(self.slot_dim, embed)
        self.v_proj = nn.Linear(self.slot_dim, embed)
        if num_learned_queries:
            self.learned_queries = nn.Parameter(
                torch.randn(num_learned_queries, embed) * query_init_std
            )
        else:
            self.register_parameter("learned_queries", None)
        self.out_features = (1 + num_learned_queries) * embed + self.goal_dim

    def forward(
        self, slots: torch.Tensor, goal: torch.Tensor, present: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Attend from the goal over the slots.

        Args:
            slots (torch.Tensor): ``[*B, K, slot_dim]``.
            goal (torch.Tensor): ``[*B, goal_dim]``.
            present (torch.Tensor, optional): ``[*B, K]`` bool; ``None``: every slot present.

        Returns:
            torch.Tensor: ``[*B, out_features]``.
        """
        if slots.shape[-1] != self.slot_dim:
            raise ValueError(
                f"Slots have feature size {slots.shape[-1]}, but this attention was built for "
                f"slot_dim={self.slot_dim}; build it with slot_dim={slots.shape[-1]}."
            )
        if goal.shape[-1] != self.goal_dim:
            raise ValueError(
                f"The goal slot has size {goal.shape[-1]}, but this attention expects "
                f"goal_dim={self.goal_dim} (the size of a slot: the goal must be a slot of the "
                "same space, e.g. the same what / where keys)."
            )
        batch = slots.shape[:-2]
        if goal.shape[:-1] != batch:
            raise ValueError(
                f"Slots of batch shape {tuple(batch)} (then K, D) and a goal of batch shape "
                f"{tuple(goal.shape[:-1])} do not match."
            )
        h, d = self.num_heads, self.head_dim
        q = self.q_proj(goal).unsqueeze(-2)  # [*B, 1, E]
        if self.learned_queries is not None:
            q = torch.cat([q, self.learned_queries.expand(*batch, -1, -1)], -2)  # [*B, Q, E]
        n_q = q.shape[-2]
        q = q.unflatten(-1, (h, d)).transpose(-2, -3)  # [*B, H, Q, d]
        k = self.k_proj(slots).unflatten(-1, (h, d)).transpose(-2, -3)  # [*B, H, K, d]
        v = self.v_proj(slots).unflatten(-1, (h, d)).transpose(-2, -3)
        logits = q @ k.transpose(-1, -2) / math.sqrt(d)  # [*B, H, Q, K]
        if present is not None:
            if present.shape != slots.shape[:-1]:
                raise ValueError(
                    f"present has shape {tuple(present.shape)}; expected the slots' "
                    f"{tuple(slots.shape[:-1])} ([*B, K])."
                )
            keep = present.to(torch.bool)[..., None, None, :]
            logits = logits.masked_fill(~keep, torch.finfo(logits.dtype).min)
            # absent slots get exactly 0 weight; no slot present: every weight 0
            weights = logits.softmax(-1) * keep.to(logits.dtype)
        else:
            weights = logits.softmax(-1)
        out = (weights @ v).transpose(-2, -3).reshape(*batch, n_q * h * d)  # [*B, Q E]
        return torch.cat([out, goal], -1)


class ConcatenatedSlots(nn.Module):
    """The ablation of :class:`GoalConditionedAttention`: the slots concatenated, then the goal.

    Reference: SMORL (Zadaianchuk, Seitzer & Martius 2021, https://arxiv.org/abs/2011.14381)
    motivates the goal attention by comparing it with networks on the concatenated state. This
    module gives that comparison on the *same* inputs, goals and relabelled data: the output is
    ``[slot_1, ..., slot_K, goal]`` with absent slots zeroed, ``out_features = num_slots *
    slot_dim + goal_dim``. It depends on the slot order and needs exactly ``num_slots`` slots,
    so it only suits slots of a fixed order (e.g. ground-truth slots).

    Args:
        slot_dim (int): feature size D of a slot.
        num_slots (int): K, the number of slots it reads.

    Keyword Args:
        goal_dim (int, optional): size of the goal slot; defaults to ``slot_dim``.

    Examples:
        >>> import torch
        >>> cat = ConcatenatedSlots(3, 2)
        >>> slots, goal = torch.ones(4, 2, 3), torch.zeros(4, 3)
        >>> present = torch.tensor([[True, False]]).expand(4, 2)
        >>> cat(slots, goal, present)[0]
        tensor([1., 1., 1., 0., 0., 0., 0., 0., 0.])
    """

    def __init__(self, slot_dim: int, num_slots: int, *, goal_dim: int | None = None) -> None:
        super().__init__()
        self.slot_dim = _check_positive_int("slot_dim", slot_dim)
        self.num_slots = _check_positive_int("num_slots", num_slots)
        self.goal_dim = _check_positive_int("goal_dim", slot_dim if goal_dim is None else goal_dim)
        self.out_features = self.num_slots * self.slot_dim + self.goal_dim

    def forward(
        self, slots: torch.Tensor, goal: torch.Tensor, present: torch.Tensor | None = None
    ) -> torch.Tensor:
        """``[*B, K, D]`` slots, ``[*B, goal_dim]`` goal, ``[*B, K]`` mask -> ``[*B, out]``."""
        if slots.shape[-2:] != (self.num_slots, self.slot_dim):
            raise ValueError(
                f"ConcatenatedSlots was built for {self.num_slots} slots of size "
                f"{self.slot_dim}, got slots of shape {tuple(slots.shape)}: it reads a fixed "
                "number of slots; use the attention for a varying number."
            )
        if goal.shape[-1] != self.goal_dim or goal.shape[:-1] != slots.shape[:-2]:
            raise ValueError(
                f"A goal of shape {tuple(goal.shape)} does not fit slots of shape "
                f"{tuple(slots.shape)} (expected [*B, {self.goal_dim}])."
            )
        if present is not None:
            slots = slots * present.to(slots.dtype).unsqueeze(-1)
        return torch.cat([slots.flatten(-2), goal], -1)


class SlotGoalNetwork(TensorDictModuleBase):
    """``MLP([GoalConditionedAttention(slots, goal), action])`` reading slots and a goal slot.

    Reference: SMORL (Zadaianchuk, Seitzer & Martius 2021, https://arxiv.org/abs/2011.14381):
    ``pi(Z, z_g) = f(A, z_g)``; the critic adds the action to the MLP input. ReLU MLP with
    Xavier-uniform weights (the reference init).

    A slot's features are the concatenation of ``slot_keys`` (default ``("slots", "what")``,
    ``("slots", "where")``; shape ``[*B, K, D_i]`` each), the goal's the concatenation of
    ``goal_keys`` (default ``("goal", "what")``, ``("goal", "where")``; ``[*B, D_i]``): the goal
    is one slot of the same space. Both are normalised by the same fixed affine map ``(x -
    in_loc) / in_scale`` (e.g. fitted to pre-training data; kept in buffers, never updated, so
    copies made by losses stay valid).

    Args:
        slot_dim (int): ``sum D_i`` of the slot keys (and the goal keys).
        out_features (int): size of the MLP output.

    Keyword Args:
        out_keys (sequence of NestedKey): where the output goes; several keys when
            ``output_transform`` returns a tuple (e.g. ``["loc", "scale"]`` with
            :class:`tensordict.nn.NormalParamExtractor`). Defaults to ``["out"]``.
        slot_keys, goal_keys (sequence of NestedKey): see above.
        present_key (NestedKey): ``[*B, K]`` bool. Defaults to ``("slots", "present")``; the
            key must be present in the input (written by
            :class:`~torchrl_oc.transforms.GroundTruthSlots` and the slot encoder transform).
        action_key (NestedKey, optional): an action fed to the MLP (critic). Defaults to none.
        action_dim (int): its size (with ``action_key``). Defaults to 0.
        num_heads, head_dim, num_learned_queries: of :class:`GoalConditionedAttention`.
            Defaults 3, 16, 0.
        num_slots (int, optional): with it, the slots are concatenated in their order
            (:class:`ConcatenatedSlots`, the no-attention ablation; exactly this many slots)
            instead of attended over. Defaults to ``None`` (the goal attention).
        num_cells (int): MLP width. Defaults to 128.
        depth (int): MLP hidden layers. Defaults to 2 (policy; the critic uses 3).
        in_loc, in_scale (torch.Tensor, optional): ``[slot_dim]`` input normalisation.
        output_transform (nn.Module, optional): applied to the MLP output.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> net = SlotGoalNetwork(7, 1, action_key="action", action_dim=2)
        >>> td = TensorDict({
        ...     "slots": TensorDict({"what": torch.randn(8, 4, 5), "where": torch.randn(8, 4, 2),
        ...                          "present": torch.ones(8, 4, dtype=torch.bool)}, [8, 4]),
        ...     "goal": {"what": torch.randn(8, 5), "where": torch.randn(8, 2)},
        ...     "action": torch.rand(8, 2)}, [8])
        >>> net(td)["out"].shape
        torch.Size([8, 1])
    """

    def __init__(
        self,
        slot_dim: int,
        out_features: int,
        *,
        out_keys: Sequence[NestedKey] = ("out",),
        slot_keys: Sequence[NestedKey] = DEFAULT_SLOT_KEYS,
        goal_keys: Sequence[NestedKey] = DEFAULT_GOAL_KEYS,
        present_key: NestedKey = ("slots", "present"),
        action_key: NestedKey | None = None,
        action_dim: int = 0,
        num_heads: int = 3,
        head_dim: int = 16,
        num_learned_queries: int = 0,
        num_slots: int | None = None,
        num_cells: int = 128,
        depth: int = 2,
        in_loc: torch.Tensor | None = None,
        in_scale: torch.Tensor | None = None,
        output_transform: nn.Module | None = None,
    ) -> None:
        super().__init__()
        if not slot_keys or not goal_keys:
            raise ValueError("slot_keys and goal_keys must each name at least one key.")
        if (action_key is None) != (action_dim == 0):
            raise ValueError(
                f"Pass action_key and a positive action_dim together (critic) or neither "
                f"(actor); got action_key={action_key!r}, action_dim={action_dim!r}."
            )
        self.slot_keys = [tuple(k) if isinstance(k, list) else k for k in slot_keys]
        self.goal_keys = [tuple(k) if isinstance(k, list) else k for k in goal_keys]
        self.present_key = present_key
        self.action_key = action_key
        self.action_dim = action_dim
        self.in_keys = [*self.slot_keys, present_key, *self.goal_keys]
        if action_key is not None:
            self.in_keys.append(action_key)
        self.out_keys = list(out_keys)
        if num_slots is None:
            self.attention = GoalConditionedAttention(
                slot_dim,
                num_heads=num_heads,
                head_dim=head_dim,
                num_learned_queries=num_learned_queries,
            )
        else:
            self.attention = ConcatenatedSlots(slot_dim, num_slots)
        self.mlp = MLP(
            in_features=self.attention.out_features + action_dim,
            out_features=out_features,
            num_cells=num_cells,
            depth=_check_positive_int("depth", depth, minimum=0),
            activation_class=nn.ReLU,
        )
        for layer in self.mlp.modules():
            if isinstance(layer, nn.Linear):
                nn.init.xavier_uniform_(layer.weight)
                nn.init.zeros_(layer.bias)
        loc = torch.zeros(slot_dim) if in_loc is None else torch.as_tensor(in_loc).float()
        scale = torch.ones(slot_dim) if in_scale is None else torch.as_tensor(in_scale).float()
        if loc.shape != (slot_dim,) or scale.shape != (slot_dim,):
            raise ValueError(
                f"in_loc and in_scale must have shape ({slot_dim},), got {tuple(loc.shape)} "
                f"and {tuple(scale.shape)}."
            )
        if not (scale > 0).all():
            raise ValueError("in_scale must be > 0 everywhere.")
        self.register_buffer("in_loc", loc)
        self.register_buffer("in_scale", scale)
        self.output_transform = output_transform

    def _read(self, tensordict: TensorDictBase, keys: list, what: str) -> torch.Tensor:
        parts = []
        for key in keys:
            value = tensordict.get(key, None)
            if value is None:
                raise ValueError(
                    f"{type(self).__name__} reads the {what} from {keys}, but the input has no "
                    f"{key!r}. Add the slot transform (GroundTruthSlots or the slot encoder) / "
                    "the goal, or pass the keys your data uses."
                )
            parts.append(value)
        return torch.cat(parts, -1) if len(parts) > 1 else parts[0]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        present = tensordict.get(self.present_key, None)
        if present is None:
            raise ValueError(
                f"The slots have no {self.present_key!r} (the [*B, K] bool padding mask): "
                "GroundTruthSlots and the slot encoder transform write it; set it to all True "
                "if every slot is real, or pass present_key=<your key>."
            )
        slots = self._read(tensordict, self.slot_keys, "slots")
        goal = self._read(tensordict, self.goal_keys, "goal slot")
        if goal.shape[-1] != slots.shape[-1]:
            raise ValueError(
                f"The goal slot ({self.goal_keys}) has size {goal.shape[-1]} but the slots "
                f"({self.slot_keys}) have size {slots.shape[-1]}: the goal must be one slot "
                "of the same space (same keys and sizes)."
            )
        if slots.shape[-1] != self.attention.slot_dim:
            raise ValueError(
                f"The slots ({self.slot_keys}) have size {slots.shape[-1]}, but this network "
                f"was built with slot_dim={self.attention.slot_dim}; build it with "
                f"slot_dim={slots.shape[-1]} or read other keys."
            )
        slots = (slots - self.in_loc) / self.in_scale
        goal = (goal - self.in_loc) / self.in_scale
        x = self.attention(slots, goal, present)
        if self.action_key is not None:
            x = torch.cat([x, tensordict.get(self.action_key)], -1)
        out = self.mlp(x)
        if self.output_transform is not None:
            out = self.output_transform(out)
        if not isinstance(out, tuple):
            out = (out,)
        if len(out) != len(self.out_keys):
            raise ValueError(
                f"The network produced {len(out)} outputs for out_keys {self.out_keys}."
            )
        for key, value in zip(self.out_keys, out):
            tensordict.set(key, value)
        return tensordict


class _TanhScale(nn.Module):
    def __init__(self, scale: float) -> None:
        super().__init__()
        self.scale = float(scale)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.scale * torch.tanh(x)


class SlotGoalActor(SlotGoalNetwork):
    """Deterministic goal-attention policy ``a = action_scale * tanh(f(A, z_g))`` (DDPG / TD3).

    Reference: SMORL (https://arxiv.org/abs/2011.14381). Keyword arguments as
    :class:`SlotGoalNetwork` (defaults: policy MLP 2 x 128).

    Args:
        slot_dim (int): size of a slot (sum of the slot keys' last dims).
        action_dim (int): size of the action.

    Keyword Args:
        action_scale (float): the action bound. Defaults to 1.
        out_key (NestedKey): defaults to ``"action"``.
        **kwargs: :class:`SlotGoalNetwork` options.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> actor = SlotGoalActor(7, 2)
        >>> td = TensorDict({
        ...     "slots": TensorDict({"what": torch.randn(3, 4, 5), "where": torch.randn(3, 4, 2),
        ...                          "present": torch.ones(3, 4, dtype=torch.bool)}, [3, 4]),
        ...     "goal": {"what": torch.randn(3, 5), "where": torch.randn(3, 2)}}, [3])
        >>> action = actor(td)["action"]
        >>> action.shape, bool(action.abs().max() <= 1)
        (torch.Size([3, 2]), True)
    """

    def __init__(
        self,
        slot_dim: int,
        action_dim: int,
        *,
        action_scale: float = 1.0,
        out_key: NestedKey = "action",
        **kwargs,
    ) -> None:
        super().__init__(
            slot_dim,
            _check_positive_int("action_dim", action_dim),
            out_keys=[out_key],
            output_transform=_TanhScale(action_scale),
            **kwargs,
        )


class SlotGoalCritic(SlotGoalNetwork):
    """Goal-attention critic ``Q(Z, z_g, a) = f(A, z_g, a)``, writing ``"state_action_value"``.

    Reference: SMORL (https://arxiv.org/abs/2011.14381). Defaults: Q MLP 3 x 128. Usable as the
    ``qvalue_network`` of torchrl's ``SACLoss`` / ``TD3Loss`` and the ``value_network`` of
    ``DDPGLoss``.

    Args:
        slot_dim (int): size of a slot.
        action_dim (int): size of the action.

    Keyword Args:
        action_key (NestedKey): defaults to ``"action"``.
        out_key (NestedKey): defaults to ``"state_action_value"``.
        depth (int): MLP hidden layers. Defaults to 3.
        **kwargs: :class:`SlotGoalNetwork` options.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> critic = SlotGoalCritic(7, 2)
        >>> td = TensorDict({
        ...     "slots": TensorDict({"what": torch.randn(3, 4, 5), "where": torch.randn(3, 4, 2),
        ...                          "present": torch.ones(3, 4, dtype=torch.bool)}, [3, 4]),
        ...     "goal": {"what": torch.randn(3, 5), "where": torch.randn(3, 2)},
        ...     "action": torch.rand(3, 2)}, [3])
        >>> critic(td)["state_action_value"].shape
        torch.Size([3, 1])
    """

    def __init__(
        self,
        slot_dim: int,
        action_dim: int,
        *,
        action_key: NestedKey = "action",
        out_key: NestedKey = "state_action_value",
        depth: int = 3,
        **kwargs,
    ) -> None:
        super().__init__(
            slot_dim,
            1,
            out_keys=[out_key],
            action_key=action_key,
            action_dim=_check_positive_int("action_dim", action_dim),
            depth=depth,
            **kwargs,
        )


def normal_param_extractor(init_scale: float = 1.0) -> NormalParamExtractor:
    """``NormalParamExtractor`` whose softplus scale is ``init_scale`` for a zero input.

    Args:
        init_scale (float): > 0.

    Examples:
        >>> import torch
        >>> loc, scale = normal_param_extractor(0.2)(torch.zeros(3, 4))
        >>> scale[0]
        tensor([0.2000, 0.2000])
    """
    if not (isinstance(init_scale, (int, float)) and math.isfinite(init_scale) and init_scale > 0):
        raise ValueError(f"init_scale must be a finite number > 0, got {init_scale!r}.")
    return NormalParamExtractor(scale_mapping=f"biased_softplus_{float(init_scale)}")


def make_slot_goal_sac_actor(
    slot_dim: int,
    action_spec,
    *,
    action_key: NestedKey = "action",
    init_scale: float = 1.0,
    **kwargs,
) -> ProbabilisticActor:
    """SAC policy: :class:`SlotGoalNetwork` -> ``(loc, scale)`` -> ``TanhNormal`` in the box.

    Reference: SMORL (https://arxiv.org/abs/2011.14381) trains this policy with SAC (Haarnoja et
    al. 2018, https://arxiv.org/abs/1801.01290). The network writes ``"loc"`` and ``"scale"``
    (``NormalParamExtractor``, softplus scale); torchrl's ``ProbabilisticActor`` samples a
    ``TanhNormal`` bounded by ``action_spec`` and writes its log-probability, as ``SACLoss``
    needs.

    Args:
        slot_dim (int): size of a slot.
        action_spec (torchrl.data.Bounded): the env's action spec.

    Keyword Args:
        action_key (NestedKey): defaults to ``"action"``.
        init_scale (float): the ``TanhNormal``'s scale (before the tanh) for a zero network
            output: ``NormalParamExtractor``'s softplus is biased to give it. The SMORL release
            starts at 0.2, so that an untrained policy moves in persistent directions (its
            actions vary smoothly with the state) instead of a near-uniform random walk.
            Defaults to 1.0.
        **kwargs: :class:`SlotGoalNetwork` options (keys, attention sizes, MLP, normalisation).

    Returns:
        ProbabilisticActor: the policy.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> actor = make_slot_goal_sac_actor(7, Bounded(-1.0, 1.0, shape=(2,)))
        >>> td = TensorDict({
        ...     "slots": TensorDict({"what": torch.randn(3, 4, 5), "where": torch.randn(3, 4, 2),
        ...                          "present": torch.ones(3, 4, dtype=torch.bool)}, [3, 4]),
        ...     "goal": {"what": torch.randn(3, 5), "where": torch.randn(3, 2)}}, [3])
        >>> action = actor(td)["action"]
        >>> action.shape, bool(action.abs().max() <= 1)
        (torch.Size([3, 2]), True)
    """
    action_dim = action_spec.shape[-1]
    net = SlotGoalNetwork(
        slot_dim,
        2 * action_dim,
        out_keys=["loc", "scale"],
        output_transform=normal_param_extractor(init_scale),
        **kwargs,
    )
    return ProbabilisticActor(
        net,
        in_keys=["loc", "scale"],
        out_keys=[action_key],
        spec=action_spec,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": action_spec.space.low, "high": action_spec.space.high},
        return_log_prob=True,
    )
