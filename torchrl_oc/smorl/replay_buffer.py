"""A replay buffer that relabels every sampled batch the SMORL way."""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.data import TensorDictReplayBuffer

from torchrl_oc.smorl.relabel import SMORLRelabeler

__all__ = ["SMORLReplayBuffer"]


class SMORLReplayBuffer(TensorDictReplayBuffer):
    """``TensorDictReplayBuffer`` whose samples are relabelled by a :class:`SMORLRelabeler`.

    Reference: SMORL (Zadaianchuk, Seitzer & Martius 2021, https://arxiv.org/abs/2011.14381).
    Like torchrl's ``HERReplayBuffer``: the sampler draws transitions, then their goals and
    rewards are relabelled from the stored episodes; the buffer's ``generator`` drives the
    sampler and the relabelling, so a seeded buffer samples reproducibly (and its state is in
    ``state_dict`` / ``dumps``). Buffer transforms run on the relabelled batch.

    :meth:`extend` takes a ``[*N, T]`` collector batch row by row (each row one env's
    contiguous data); store whole episodes (the future goals never cross a ``done``).

    Args:
        relabeler (SMORLRelabeler): the goal relabelling.

    Keyword Args:
        **kwargs: :class:`torchrl.data.TensorDictReplayBuffer` arguments (``storage``,
            ``sampler``, ``batch_size``, ``generator``, ``transform`` ...).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import LazyTensorStorage
        >>> from torchrl_oc.smorl import GoalSpaceDensity, MatchingReward, SMORLRelabeler
        >>> K, T = 3, 4
        >>> def episode():
        ...     w = torch.rand(T + 1, K, 2)
        ...     slots = lambda x: TensorDict({"what": torch.eye(K).expand(T, K, K), "where": x,
        ...                                   "present": torch.ones(T, K, dtype=torch.bool)}, [T, K])
        ...     goal = TensorDict({"what": torch.eye(K)[[1]].expand(T, K),
        ...                        "where": torch.rand(1, 2).expand(T, 2)}, [T])
        ...     return TensorDict({"slots": slots(w[:-1]), "goal": goal, "action": torch.rand(T, 2),
        ...                        "next": {"slots": slots(w[1:]), "goal": goal.clone(),
        ...                                 "reward": torch.zeros(T, 1),
        ...                                 "done": torch.arange(T)[:, None] == T - 1}}, [T])
        >>> density = GoalSpaceDensity(2).fit(torch.rand(50, K, 2))
        >>> rb = SMORLReplayBuffer(SMORLRelabeler(MatchingReward(), density, max_episode_steps=T),
        ...                        storage=LazyTensorStorage(100), batch_size=10,
        ...                        generator=torch.Generator().manual_seed(0))
        >>> for _ in range(5):
        ...     _ = rb.extend(episode())
        >>> batch = rb.sample()
        >>> batch["goal_source"].bincount(minlength=3).tolist()  # 10 / 50 / 40 %
        [1, 5, 4]
    """

    def __init__(self, relabeler: SMORLRelabeler, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.relabeler = relabeler

    def extend(self, data: TensorDictBase, *args: Any, **kwargs: Any) -> torch.Tensor:
        if isinstance(data, TensorDictBase) and data.batch_dims > 1:
            data = data.reshape(-1)
        return super().extend(data, *args, **kwargs)

    def _sample(self, batch_size: int) -> tuple[Any, dict]:
        transform = self._transform
        self._transform = None
        try:
            data, info = super()._sample(batch_size)
        finally:
            self._transform = transform
        index = info["index"]
        if isinstance(index, tuple):
            index = index[0]
        stored = self._storage._storage[: len(self._storage)]
        with data.unlock_():
            data = self.relabeler(data, torch.as_tensor(index), stored, generator=self._rng)
            if transform is not None and len(transform):
                data = transform(data)
        return data, info
