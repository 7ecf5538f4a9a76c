"""Ground-truth slots from the simulator state: the oracle representation of SMORL.

SMORL's ground-truth variant (Zadaianchuk, Seitzer & Martius, "Self-supervised Visual
Reinforcement Learning with Object-centric Representations", ICLR 2021,
https://arxiv.org/abs/2011.14381; thesis ch. 4) replaces the slot encoder by the true state:
one slot per entity (the arm and each object), ``z_what`` a one-hot identity, ``z_where`` the
true xy. :class:`GroundTruthSlots` writes exactly the keys of the slot encoder transform
(``("slots", "embedding" | "mask" | "where" | "what" | "present")``, see DESIGN.md), so every
consumer (policies, :class:`~torchrl_oc.smorl.MatchingReward`, relabelling) works with both.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import Transform

from torchrl_oc.utils.tensordict import set_child

__all__ = ["GroundTruthSlots"]

#: most pucks of MultiObjectRearrange (one colour each)
_MAX_OBJECTS = 4


class GroundTruthSlots(Transform):
    """Slots ``[*B, K]`` (arm first, then each object) from the true positions.

    Reference: SMORL, Zadaianchuk, Seitzer & Martius 2021, https://arxiv.org/abs/2011.14381
    (ground-truth variant: ``z_what`` one-hot identity over arm + objects, ``z_where`` true xy).

    Writes under ``slots_key`` a sub-tensordict of batch shape ``[*B, K]`` (``K = N + 1`` with
    the arm, else ``N``):

    * ``"what"`` ``[*B, K, 1 + max_objects]``: one-hot identity; index 0 is the arm, ``k + 1``
      puck k. The size does not depend on N, so a policy trained with 2 objects reads 1 or 3.
    * ``"where"`` ``[*B, K, 2]``: true xy in metres (arm: the gripper, ``observation[..., :2]``;
      puck k: ``objects_position[..., k, :]``).
    * ``"present"`` ``[*B, K]`` bool: all ``True``.
    * ``"embedding"`` ``[*B, K, 3 + max_objects]``: ``cat(what, where)``.
    * ``"mask"`` ``[*B, K, h, w]``: only with ``segmentation_key`` (the env's per-pixel entity
      ids: 0 background, ``k + 1`` puck k, ``N + 1`` the robot): the entity's pixels as 0 / 1
      (hard masks; background pixels belong to no slot).

    Written at reset and at every step (``_call``), and by :meth:`forward` on any tensordict
    (e.g. replay samples, with the keys under ``"next"`` too if asked by the caller).

    Keyword Args:
        observation_key (NestedKey): the observation; its first two entries are the gripper xy.
            Defaults to ``"observation"``.
        positions_key (NestedKey): the objects' xy ``[*B, N, 2]``. Defaults to
            ``("objects", "position")``.
        slots_key (NestedKey): output sub-tensordict. Defaults to ``"slots"``.
        include_arm (bool): add the arm slot. Defaults to ``True``.
        max_objects (int): size of the identity code less the arm. Defaults to 4.
        segmentation_key (NestedKey, optional): per-pixel ids to build ``"mask"`` from.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl_oc.envs import make_env
        >>> env = TransformedEnv(make_env("MultiObjectRearrange", n_objects=2), GroundTruthSlots())
        >>> td = env.rollout(3)
        >>> td["slots"].shape, td["slots", "what"].shape, td["next", "slots", "where"].shape
        (torch.Size([3, 3]), torch.Size([3, 3, 5]), torch.Size([3, 3, 2]))
        >>> td["slots", "what"][0].argmax(-1).tolist(), bool(td["slots", "present"].all())
        ([0, 1, 2], True)
        >>> bool((td["slots", "where"][:, 1:] == td["objects", "position"]).all())
        True
        >>> env.close()
    """

    def __init__(
        self,
        *,
        observation_key: NestedKey = "observation",
        positions_key: NestedKey = ("objects", "position"),
        slots_key: NestedKey = "slots",
        include_arm: bool = True,
        max_objects: int = _MAX_OBJECTS,
        segmentation_key: NestedKey | None = None,
    ) -> None:
        if isinstance(max_objects, bool) or not isinstance(max_objects, int) or max_objects < 1:
            raise ValueError(f"max_objects must be a positive int, got {max_objects!r}.")
        in_keys = [observation_key, positions_key]
        if segmentation_key is not None:
            in_keys.append(segmentation_key)
        super().__init__(in_keys=in_keys, out_keys=[slots_key])
        self.observation_key = observation_key
        self.positions_key = positions_key
        self.slots_key = slots_key
        self.include_arm = bool(include_arm)
        self.max_objects = max_objects
        self.segmentation_key = segmentation_key

    @property
    def what_dim(self) -> int:
        """Size of ``"what"``: 1 (arm) + ``max_objects``."""
        return 1 + self.max_objects

    @property
    def slot_dim(self) -> int:
        """Size of ``cat(what, where)`` (the embedding)."""
        return self.what_dim + 2

    def _identities(self, n_objects: int, device) -> torch.Tensor:
        if n_objects > self.max_objects:
            raise ValueError(
                f"{n_objects} objects, but GroundTruthSlots was built with "
                f"max_objects={self.max_objects}; raise max_objects."
            )
        ids = torch.arange(0 if self.include_arm else 1, n_objects + 1, device=device)
        return F.one_hot(ids, self.what_dim).float()  # [K, what_dim]

    def slots(self, tensordict: TensorDictBase) -> TensorDictBase:
        """The slots of ``tensordict`` (any batch shape), as a ``[*B, K]`` tensordict."""
        obs = tensordict.get(self.observation_key, None)
        pos = tensordict.get(self.positions_key, None)
        if obs is None or pos is None:
            missing = self.observation_key if obs is None else self.positions_key
            raise ValueError(
                f"GroundTruthSlots needs {self.observation_key!r} (gripper xy first) and "
                f"{self.positions_key!r} (objects' xy, [*B, N, 2]); the input has no "
                f"{missing!r}. Use it on MultiObjectRearrange or pass the keys your env writes."
            )
        batch = tensordict.batch_size
        n = pos.shape[-2]
        where = pos[..., :2].float()
        if self.include_arm:
            where = torch.cat([obs[..., None, :2].float(), where], -2)
        k = where.shape[-2]
        what = self._identities(n, where.device).expand(*batch, k, self.what_dim)
        out = TensorDict(
            {
                "what": what.clone(),
                "where": where,
                "present": torch.ones(*batch, k, dtype=torch.bool, device=where.device),
                "embedding": torch.cat([what, where], -1),
            },
            batch_size=(*batch, k),
            device=tensordict.device,
        )
        if self.segmentation_key is not None:
            seg = tensordict.get(self.segmentation_key)
            ids = torch.arange(1, n + 1, device=seg.device)
            if self.include_arm:
                ids = torch.cat([ids.new_tensor([n + 1]), ids])
            ids = ids.view(*([1] * len(batch)), k, 1, 1)
            out.set("mask", (seg.unsqueeze(-3) == ids).float())
        return out

    def goal_slots(
        self, tensordict: TensorDictBase, goal_key: NestedKey = "desired_goal"
    ) -> TensorDictBase:
        """The goal as slots ``[*B, N]``: puck k's identity with its goal xy (no arm slot).

        These are the sub-goals of SMORL's evaluation by composition for the ground-truth
        variant (:class:`~torchrl_oc.smorl.SubgoalComposer`).

        Examples:
            >>> import torch
            >>> from tensordict import TensorDict
            >>> td = TensorDict({"desired_goal": torch.tensor([[1.2, 0.6], [1.4, 0.9]])})
            >>> goals = GroundTruthSlots().goal_slots(td)
            >>> goals["what"].argmax(-1).tolist(), goals["where"].tolist()
            ([1, 2], [[1.2000000476837158, 0.6000000238418579], [1.399999976158142, 0.8999999761581421]])
        """
        goal = tensordict.get(goal_key)[..., :2].float()
        batch = tensordict.batch_size
        n = goal.shape[-2]
        ids = torch.arange(1, n + 1, device=goal.device)
        what = F.one_hot(ids, self.what_dim).float().expand(*batch, n, self.what_dim).clone()
        return TensorDict(
            {
                "what": what,
                "where": goal,
                "present": torch.ones(*batch, n, dtype=torch.bool, device=goal.device),
                "embedding": torch.cat([what, goal], -1),
            },
            batch_size=(*batch, n),
        )

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        set_child(next_tensordict, self.slots_key, self.slots(next_tensordict))
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict)

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        pos_spec = observation_spec[self.positions_key]
        n = pos_spec.shape[-2]
        k = n + int(self.include_arm)
        if n > self.max_objects:
            self._identities(n, None)  # raises the clear error
        batch = observation_spec.shape
        shape = (*batch, k)
        device = observation_spec.device
        slots = Composite(
            what=Bounded(0.0, 1.0, shape=(*shape, self.what_dim), dtype=torch.float32),
            where=Unbounded((*shape, 2), dtype=torch.float32),
            present=Categorical(2, shape=shape, dtype=torch.bool),
            embedding=Unbounded((*shape, self.slot_dim), dtype=torch.float32),
            shape=shape,
            device=device,
        )
        if self.segmentation_key is not None:
            h, w = observation_spec[self.segmentation_key].shape[-2:]
            slots["mask"] = Bounded(0.0, 1.0, shape=(*shape, h, w), dtype=torch.float32)
        observation_spec[self.slots_key] = slots
        return observation_spec
