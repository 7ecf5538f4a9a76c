"""Hindsight Experience Replay with the fixes torchrl 0.14.1's ``HERReplayBuffer`` needs.

HER (Andrychowicz et al., "Hindsight Experience Replay", NeurIPS 2017,
https://arxiv.org/abs/1707.01495) relabels a share of every sampled batch with goals achieved
later in the same episode. torchrl 0.14.1 ships :class:`torchrl.data.HERReplayBuffer`; this module
subclasses it and fixes, in this one place, what breaks it for goal-conditioned DDPG/SAC:

1. **Wrap-around crash.** Its episode cache is keyed on the storage's write cursor, which is a
   tensor after an ``extend``; once the storage is full, comparing the cache key raises
   ``Boolean value of Tensor with more than one value is ambiguous``. Here the key holds ints.
2. **Goal timing.** Its ``future`` strategy reads the root ``achieved_goal`` at a future index,
   i.e. the achieved goal *before* that step, which includes the current state. The HER paper
   (and the CAI reference code) draws goals from the achieved goals of steps ``t+1 .. T``. With
   the default ``achieved_goal_key=("next", "achieved_goal")`` used here, the goal for transition
   ``t`` is the next-state achieved goal of a transition ``t' >= t`` of the same episode, i.e. of
   state ``t'+1`` in ``t+1 .. T``.
3. **Several envs in one batch.** Episode boundaries come from ``("next", "done")`` of a 1-D
   storage. A collector batch of ``N`` envs is ``[N, T]``; flattened, one env's unfinished episode
   runs into the next env's data. :meth:`HERReplayBuffer.extend` marks the last step of every row
   of a multi-dimensional batch as done and truncated (not terminated, so bootstrapping is kept)
   before flattening it, on a copy (the caller's data is not modified).
4. **Transforms after relabelling.** torchrl applies the buffer's transforms before relabelling,
   so a reward transform (e.g. :class:`~torchrl_oc.cai.bonus.CAIRewardBonus`) would see the old
   reward and then be overwritten. Here the transforms run on the relabelled batch.

One addition: ``goal_pool`` / ``goal_pool_ratio`` relabel a further share of each batch with goals
drawn from a pool of the env's goals (rlkit's ``fraction_goals_env_goals``, used by the SMORL
release's SAC baseline beside HER's future goals).
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import HERReplayBuffer as _TorchRLHERReplayBuffer
from torchrl.data.replay_buffers.her import _resolve_cursor
from torchrl.data.replay_buffers.storages import Storage

__all__ = ["HERReplayBuffer"]


class HERReplayBuffer(_TorchRLHERReplayBuffer):
    """torchrl's :class:`~torchrl.data.HERReplayBuffer` with four fixes (see the module docstring).

    Same arguments as torchrl's buffer (``reward_fn``, ``her_ratio``, ``strategy``, ``goal_key``,
    ``sampler``, ``storage``, ``transform``, ``batch_size``, ...), except that
    ``achieved_goal_key`` defaults to ``("next", "achieved_goal")`` (fix 2). Reference: HER,
    Andrychowicz et al. 2017, https://arxiv.org/abs/1707.01495.

    ``reward_fn`` receives the relabelled transitions and must return the reward ``[*B, 1]``; for
    Fetch-style sparse rewards use :class:`~torchrl_oc.data.goal_reward.GoalReachedReward`.

    Args:
        reward_fn (Callable[[TensorDictBase], torch.Tensor]): reward of relabelled transitions.

    Keyword Args:
        achieved_goal_key (NestedKey): where relabelled goals are read. Defaults to
            ``("next", "achieved_goal")``.
        mark_batch_ends (bool): mark the last step of every row of a multi-dimensional batch as an
            episode boundary in :meth:`extend` (fix 3). Defaults to ``True``.
        truncated_key (NestedKey): the truncation flag set with ``end_key`` at those batch ends.
            Defaults to ``("next", "truncated")``.
        goal_pool (torch.Tensor, optional): goals ``[P, *goal_shape]`` (e.g. the env's, see
            :meth:`~torchrl_oc.envs.multi_object_rearrange.MultiObjectRearrangeEnv.sample_goals`).
        goal_pool_ratio (float): share of each batch, after HER's ``her_ratio``, whose goal is
            drawn from ``goal_pool`` (with the buffer's generator) and whose reward ``reward_fn``
            recomputes; ``her_ratio + goal_pool_ratio <= 1``. Defaults to 0.
        **kwargs: the other arguments of :class:`torchrl.data.HERReplayBuffer`.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import LazyTensorStorage
        >>> from torchrl_oc.data import GoalReachedReward, HERReplayBuffer
        >>> rb = HERReplayBuffer(GoalReachedReward(0.05), storage=LazyTensorStorage(100),
        ...                      batch_size=8)
        >>> def episodes(n_envs, steps):  # a [n_envs, steps] collector-like batch
        ...     ag = torch.randn(n_envs, steps + 1, 3)
        ...     return TensorDict({
        ...         "observation": torch.randn(n_envs, steps, 5), "achieved_goal": ag[:, :-1],
        ...         "desired_goal": torch.zeros(n_envs, steps, 3),
        ...         "action": torch.rand(n_envs, steps, 2),
        ...         "next": {"achieved_goal": ag[:, 1:], "desired_goal": torch.zeros(n_envs, steps, 3),
        ...                  "reward": -torch.ones(n_envs, steps, 1),
        ...                  "done": torch.zeros(n_envs, steps, 1, dtype=torch.bool),
        ...                  "terminated": torch.zeros(n_envs, steps, 1, dtype=torch.bool),
        ...                  "truncated": torch.zeros(n_envs, steps, 1, dtype=torch.bool)},
        ...     }, [n_envs, steps])
        >>> for _ in range(30):  # 30 extends of 2 envs x 5 steps wrap the 100-slot storage
        ...     _ = rb.extend(episodes(2, 5))
        >>> batch = rb.sample()
        >>> batch["desired_goal"].shape, batch["next", "reward"].shape
        (torch.Size([8, 3]), torch.Size([8, 1]))
        >>> int(rb.storage[:]["next", "done"].sum())  # every env row ends at a boundary
        20
    """

    def __init__(
        self,
        reward_fn,
        *,
        achieved_goal_key: NestedKey = ("next", "achieved_goal"),
        mark_batch_ends: bool = True,
        truncated_key: NestedKey = ("next", "truncated"),
        goal_pool: torch.Tensor | None = None,
        goal_pool_ratio: float = 0.0,
        **kwargs: Any,
    ) -> None:
        super().__init__(reward_fn, achieved_goal_key=achieved_goal_key, **kwargs)
        self.mark_batch_ends = mark_batch_ends
        self.truncated_key = truncated_key
        goal_pool_ratio = float(goal_pool_ratio)
        if not 0.0 <= goal_pool_ratio <= 1.0 - self.her_ratio + 1e-9:
            raise ValueError(
                f"goal_pool_ratio must be in [0, 1 - her_ratio] = [0, {1 - self.her_ratio:g}] "
                f"(the shares of HER's and the pool's goals add up), got {goal_pool_ratio}."
            )
        if goal_pool_ratio > 0 and (goal_pool is None or len(goal_pool) == 0):
            raise ValueError(
                f"goal_pool_ratio={goal_pool_ratio} needs a non-empty goal_pool [P, *goal_shape]."
            )
        self.goal_pool = goal_pool
        self.goal_pool_ratio = goal_pool_ratio

    # Fix 1: plain ints in the cache key (the cursor is a tensor after an extend).
    def _storage_cache_key(self, storage: Storage) -> tuple:
        return (
            len(storage),
            _resolve_cursor(getattr(storage, "_last_cursor", None)),
            bool(getattr(storage, "_is_full", False)),
        )

    # Fix 3: episode boundaries at the end of every row of a [N, T] batch.
    def extend(self, data: TensorDictBase, *args: Any, **kwargs: Any) -> torch.Tensor:
        """Store a batch of transitions; a ``[*N, T]`` batch is flattened row by row.

        With ``mark_batch_ends`` the last step (along the last batch dim) of every row is marked
        done and truncated first, so that HER's future goals and episode-based samplers never
        cross from one env's data into another's. The caller's tensordict is not modified.

        Returns:
            torch.Tensor: the storage indices written (flat).
        """
        if isinstance(data, TensorDictBase) and data.batch_dims > 1:
            data = data.copy()
            if self.mark_batch_ends:
                for key in (self.end_key, self.truncated_key):
                    flag = data.get(key, None)
                    if flag is None:
                        raise KeyError(
                            f"HERReplayBuffer.extend marks the end of every row of a "
                            f"{data.batch_dims}-d batch in {key!r}, but the data has no such key. "
                            "Store flattened single-env data, pass mark_batch_ends=False, or set "
                            "truncated_key to an existing flag."
                        )
                    flag = flag.clone()
                    flag[..., -1, :] = True
                    data.set(key, flag)
            data = data.reshape(-1)
        return super().extend(data, *args, **kwargs)

    # Fix 4: the buffer's transforms run on the relabelled batch (HER's, then the pool's).
    def _sample(self, batch_size: int) -> tuple[Any, dict]:
        transform = self._transform
        self._transform = None
        try:
            data, info = super()._sample(batch_size)
        finally:
            self._transform = transform
        self._relabel_from_pool(data)
        if transform is not None and len(transform):
            with data.unlock_():
                data = transform(data)
        return data, info

    def _relabel_from_pool(self, data: TensorDictBase) -> None:
        n = data.shape[0]
        n_pool = int(n * self.goal_pool_ratio)
        if n_pool == 0:
            return
        start = int(n * self.her_ratio)
        part = data[start : start + n_pool]
        pick = torch.randint(len(self.goal_pool), (part.shape[0],), generator=self._rng)
        goal = part.get(self.goal_key)
        goals = self.goal_pool[pick].to(device=goal.device, dtype=goal.dtype)
        if goals.shape != goal.shape:
            raise ValueError(
                f"HERReplayBuffer: goal_pool holds goals of shape {tuple(goals.shape[1:])}, but "
                f"the stored {self.goal_key!r} is {tuple(goal.shape[1:])}."
            )
        with data.unlock_():
            part.set_(self.goal_key, goals)
            next_goal_key = self._next_key(self.goal_key)
            if part.get(next_goal_key, None) is not None:
                part.set_(next_goal_key, goals)
            part.set_(self.reward_key, self.reward_fn(part))
