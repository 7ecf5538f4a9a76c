"""CAI reward bonus (CAI-bonus): a replay-buffer transform adding the agent's influence to rewards.

Seitzer, Schölkopf & Martius 2021, https://arxiv.org/abs/2106.03443, section 5.1:
``r <- r + scale * clip(C(s_{t+1}), 0, c_max)``, the total then clipped to ``<= 0`` for the
sparse -1/0 Fetch rewards.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.envs.transforms import Transform

__all__ = ["CAIRewardBonus"]


class CAIRewardBonus(Transform):
    """Add the causal action influence of the next state to the reward of replayed transitions.

    CAI-bonus of Seitzer, Schölkopf & Martius, "Causal Influence Detection for Improving
    Efficiency in Reinforcement Learning", NeurIPS 2021, https://arxiv.org/abs/2106.03443::

        r <- r + scale * clip(C(s_{t+1}), 0, c_max)        then  r <- min(r, clip_max)

    with the paper's defaults ``scale=0.2``, ``c_max=2`` and ``clip_max=0`` (the sparse Fetch
    reward is -1/0). In intrinsic mode (``intrinsic=True``, or :meth:`intrinsic` for the paper's
    intrinsic-only run: ``scale=1``, ``c_max=10``, no total clip) the task reward is replaced:
    ``r <- scale * clip(C(s_{t+1}), 0, c_max)``.

    This is a replay-buffer transform: pass it as ``transform=`` of a
    :class:`~torchrl.data.TensorDictReplayBuffer` (or append it). The buffer calls
    :meth:`forward` on every sampled batch; the new reward is computed out of place and set on the
    sample, so the stored data is never modified (the sample is a copy of the storage rows). The
    score ``C(s_{t+1})`` must be stored with the transitions: score the data with
    ``CAIScorer(model, spec, observation_key=("next", "observation"),
    out_key=("next", "cai_score"))`` before (or after, rescoring) ``rb.extend``. Under HER, use
    :class:`torchrl_oc.data.HERReplayBuffer`, which applies the transforms *after* relabelling;
    torchrl 0.14's own ``HERReplayBuffer`` applies them before and then overwrites the relabelled
    rewards, losing the bonus on those rows.

    The score must have the reward's shape (``[*B, 1]``) or that shape without the trailing
    singleton dim; any batch shape works.

    **Schedule.** ``scale`` may be a float or a callable ``schedule(step) -> float``. ``step`` is
    the counter :attr:`num_steps`, which the user advances with :meth:`step` (e.g. once per
    training episode or per update) or sets directly (``bonus.num_steps = 1000``). It is stored
    in the transform's ``state_dict`` (hence in the replay buffer's checkpoint). For a float
    ``scale`` the counter is ignored.

    Args:
        scale (float or callable): bonus weight ``lambda``, or a schedule
            ``schedule(num_steps) -> float``. Defaults to 0.2.

    Keyword Args:
        c_max (float, optional): upper clip of the score (the lower clip is 0). ``None`` disables
            the upper clip. Defaults to 2.0.
        clip_max (float, optional): upper bound of the total reward. ``None`` disables it.
            Defaults to 0.0 (``None`` in intrinsic mode unless given).
        intrinsic (bool): replace the task reward by the bonus. Defaults to ``False``.
        score_key (NestedKey): the stored score ``C(s_{t+1})``. Defaults to
            ``("next", "cai_score")``.
        reward_key (NestedKey): the reward read and written. Defaults to ``("next", "reward")``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
        >>> td = TensorDict(
        ...     {"next": {"reward": -torch.ones(4, 1),
        ...               "cai_score": torch.tensor([[-1.0], [1.0], [3.0], [20.0]])}},
        ...     [4],
        ... )
        >>> CAIRewardBonus()(td.clone())["next", "reward"].squeeze(-1)
        tensor([-1.0000, -0.8000, -0.6000, -0.6000])
        >>> CAIRewardBonus.intrinsic()(td.clone())["next", "reward"].squeeze(-1)
        tensor([ 0.,  1.,  3., 10.])
        >>> bonus = CAIRewardBonus(scale=lambda step: 0.1 * step, clip_max=None)
        >>> bonus.step(3)
        >>> bonus(td.clone())["next", "reward"].squeeze(-1)
        tensor([-1.0000, -0.7000, -0.4000, -0.4000])
        >>> rb = TensorDictReplayBuffer(storage=LazyTensorStorage(10), transform=CAIRewardBonus())
        >>> _ = rb.extend(td)
        >>> bool((rb.sample(8)["next", "reward"] > -1).any()), bool((td["next", "reward"] == -1).all())
        (True, True)
    """

    def __init__(
        self,
        scale: float | Callable[[int], float] = 0.2,
        *,
        c_max: float | None = 2.0,
        clip_max: float | None = 0.0,
        intrinsic: bool = False,
        score_key: NestedKey = ("next", "cai_score"),
        reward_key: NestedKey = ("next", "reward"),
    ) -> None:
        if not callable(scale):
            self._check_scale(scale, "scale")
        if c_max is not None:
            if not isinstance(c_max, (int, float)) or not math.isfinite(c_max) or c_max < 0:
                raise ValueError(
                    f"c_max must be a finite number >= 0 (the score is clipped to [0, c_max]), "
                    f"got {c_max!r}. Pass c_max=None for no upper clip."
                )
        if clip_max is not None and (
            not isinstance(clip_max, (int, float)) or not math.isfinite(clip_max)
        ):
            raise ValueError(f"clip_max must be a finite number or None, got {clip_max!r}.")
        super().__init__(in_keys=[score_key, reward_key], out_keys=[reward_key])
        self.scale = scale
        self.c_max = None if c_max is None else float(c_max)
        self.clip_max = None if clip_max is None else float(clip_max)
        self.intrinsic_mode = bool(intrinsic)
        self.score_key = score_key
        self.reward_key = reward_key
        self.register_buffer("_num_steps", torch.zeros((), dtype=torch.long))

    @classmethod
    def intrinsic(
        cls,
        scale: float | Callable[[int], float] = 1.0,
        *,
        c_max: float | None = 10.0,
        clip_max: float | None = None,
        score_key: NestedKey = ("next", "cai_score"),
        reward_key: NestedKey = ("next", "reward"),
    ) -> CAIRewardBonus:
        """The paper's intrinsic-only reward: ``r <- scale * clip(C(s_{t+1}), 0, c_max)``.

        Args:
            scale (float or callable): defaults to 1.0 (paper).

        Keyword Args:
            c_max (float, optional): defaults to 10.0 (paper).
            clip_max (float, optional): defaults to ``None`` (no total clip).
            score_key (NestedKey): defaults to ``("next", "cai_score")``.
            reward_key (NestedKey): defaults to ``("next", "reward")``.

        Returns:
            CAIRewardBonus: a transform with ``intrinsic=True``.
        """
        return cls(
            scale,
            c_max=c_max,
            clip_max=clip_max,
            intrinsic=True,
            score_key=score_key,
            reward_key=reward_key,
        )

    @staticmethod
    def _check_scale(value, what: str) -> float:
        if (
            isinstance(value, bool)
            or not isinstance(value, (int, float))
            or not math.isfinite(value)
            or value < 0
        ):
            raise ValueError(f"{what} must be a finite number >= 0, got {value!r}.")
        return float(value)

    @property
    def num_steps(self) -> int:
        """The schedule counter (see the class docstring); settable."""
        return int(self._num_steps)

    @num_steps.setter
    def num_steps(self, value: int) -> None:
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise ValueError(f"num_steps must be a non-negative int, got {value!r}.")
        self._num_steps.fill_(value)

    def step(self, n: int = 1) -> None:
        """Advance the schedule counter by ``n``.

        Args:
            n (int): number of steps. Defaults to 1.
        """
        if isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise ValueError(f"n must be a non-negative int, got {n!r}.")
        self._num_steps.add_(n)

    def current_scale(self) -> float:
        """The scale at the current counter value.

        Returns:
            float: ``scale`` or ``scale(num_steps)``.
        """
        if callable(self.scale):
            return self._check_scale(
                self.scale(self.num_steps), f"The schedule's value at step {self.num_steps}"
            )
        return float(self.scale)

    def bonus(self, score: torch.Tensor) -> torch.Tensor:
        """The bonus ``scale * clip(score, 0, c_max)`` (out of place).

        Args:
            score (torch.Tensor): scores of any shape.

        Returns:
            torch.Tensor: the bonus, same shape as ``score``.
        """
        return self.current_scale() * score.clamp(min=0.0, max=self.c_max)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write the new reward on a sampled batch (see the class docstring).

        Args:
            tensordict (TensorDictBase): a replay sample with ``score_key`` (and ``reward_key``
                unless in intrinsic mode), any batch shape.

        Returns:
            TensorDictBase: the same tensordict, with ``reward_key`` replaced.
        """
        score = tensordict.get(self.score_key, None)
        if score is None:
            raise KeyError(
                f"CAIRewardBonus: the score key {self.score_key!r} is not in the sampled data. "
                "Score the transitions before sampling, e.g. with "
                "CAIScorer(model, action_spec, observation_key=('next', 'observation'), "
                "out_key=('next', 'cai_score')) on the data you extend the buffer with, or pass "
                "score_key= where your scores are."
            )
        reward = tensordict.get(self.reward_key, None)
        if reward is None and not self.intrinsic_mode:
            raise KeyError(
                f"CAIRewardBonus: the reward key {self.reward_key!r} is not in the sampled data; "
                "pass reward_key= where the task reward is stored."
            )
        if not score.is_floating_point():
            raise TypeError(
                f"CAIRewardBonus: {self.score_key!r} must be a float tensor, got {score.dtype}."
            )
        if reward is not None:
            if score.shape != reward.shape:
                if score.shape == reward.shape[:-1] and reward.shape[-1:] == (1,):
                    score = score.unsqueeze(-1)
                elif score.shape[:-1] == reward.shape and score.shape[-1:] == (1,):
                    score = score.squeeze(-1)
                else:
                    raise ValueError(
                        f"CAIRewardBonus: score {self.score_key!r} has shape "
                        f"{tuple(score.shape)}, reward {self.reward_key!r} has shape "
                        f"{tuple(reward.shape)}; they must match (up to a trailing dim of 1)."
                    )
            score = score.to(reward.dtype) if reward.is_floating_point() else score
        if not torch.isfinite(score).all():
            raise ValueError(
                f"CAIRewardBonus: {self.score_key!r} contains NaN or inf values; rescore the "
                "data (CAIScorer rejects non-finite observations) before sampling."
            )
        new_reward = self.bonus(score)
        if not self.intrinsic_mode:
            new_reward = reward + new_reward
        if self.clip_max is not None:
            new_reward = new_reward.clamp(max=self.clip_max)
        tensordict.set(self.reward_key, new_reward)
        return tensordict

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        raise RuntimeError(
            "CAIRewardBonus is a replay-buffer transform (it reads the stored score of the next "
            "state); pass it as transform= of a replay buffer, not to a TransformedEnv."
        )

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        return self._call(tensordict_reset)

    def __repr__(self) -> str:
        scale = (
            getattr(self.scale, "__name__", repr(self.scale))
            if callable(self.scale)
            else (self.scale)
        )
        return (
            f"{type(self).__name__}(scale={scale}, c_max={self.c_max}, clip_max={self.clip_max}, "
            f"intrinsic={self.intrinsic_mode}, score_key={self.score_key!r}, "
            f"reward_key={self.reward_key!r}, num_steps={self.num_steps})"
        )
