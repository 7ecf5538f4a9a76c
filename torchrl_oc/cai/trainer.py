"""Online training of the CAI transition model next to an RL agent, and (re)scoring of the buffer.

Causal action influence in RL (Seitzer, Schölkopf & Martius 2021,
https://arxiv.org/abs/2106.03443) keeps a transition model trained on the agent's own replay
data: every new episode is scored when it is stored, the model trains on a schedule
(:class:`~torchrl_oc.cai.schedule.CAISchedule`), and after each training call the whole buffer
is rescored, so that the reward bonus (:class:`~torchrl_oc.cai.bonus.CAIRewardBonus`) and the
episode priorities (:class:`~torchrl_oc.cai.sampler.CAIPrioritizedSampler`) follow the model.
"""

from __future__ import annotations

import collections
import contextlib
import copy
import time
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import ReplayBuffer
from torchrl.objectives.common import LossModule
from torchrl.trainers import TrainerHookBase
from tqdm.auto import tqdm

from torchrl_oc.cai.schedule import CAISchedule
from torchrl_oc.cai.scorer import CAIScorer

__all__ = ["CAITrainer", "NonFiniteError"]


class NonFiniteError(ValueError):
    """Training produced a NaN or infinite loss, score or priority (the state was not changed)."""


class CAITrainer(TrainerHookBase):
    """Store, score and rescore episodes, and train the CAI model on the reference schedule.

    One call per collected batch, :meth:`extend` (also ``trainer(batch)``), does what the CAI
    agents of Seitzer, Schölkopf & Martius, "Causal Influence Detection for Improving Efficiency
    in Reinforcement Learning", NeurIPS 2021, https://arxiv.org/abs/2106.03443, do after every
    episode:

    1. score the batch: ``score_key`` ``= C(s_t)`` and ``next_score_key`` ``= C(s_{t+1})``
       (zeros while the model is untrained);
    2. store it in ``replay_buffer`` and, with ``update_priorities``, hand the scores ``C(s_t)``
       to the buffer's sampler (``rb.update_priority``);
    3. when the schedule says so, train the model (``loss_module``, e.g.
       :class:`~torchrl_oc.objectives.transition.TransitionModelLoss`) for the scheduled number of
       Adam steps on batches drawn from the stored transitions (a share ``p_recent`` from the
       latest ``train_every`` episodes), then rescore the whole buffer in place (or, with
       ``rescore_latest_episodes``, only the latest episodes on all but every
       ``full_rescore_every``-th call, as the authors' ``OnlineModelTrainer`` can).

    Rescoring needs each distinct state once: ``C(s_{t+1})`` is copied from the next stored
    transition wherever its observation is the same state, and scored only at episode ends.

    It is a torchrl trainer hook (:meth:`register` adds it as a ``"batch_process"`` op of a
    :class:`torchrl.trainers.Trainer`, where it replaces the replay-buffer hook's ``extend``),
    and a plain callable for a hand-written loop. :meth:`state_dict` holds the model, the
    optimiser, the schedule position, the recent-episode windows and the RNG.

    Args:
        loss_module (LossModule): the transition-model loss; its parameters are trained.
        scorer (CAIScorer): scores states with the same model (a single model).
        replay_buffer (ReplayBuffer): where the episodes are stored (e.g. a
            :class:`~torchrl_oc.data.her.HERReplayBuffer`).

    Keyword Args:
        schedule (CAISchedule): defaults to ``CAISchedule.reference()``.
        batch_size (int): model batch size. Defaults to 500.
        lr (float): Adam learning rate. Defaults to 8e-4.
        betas (tuple): Adam betas. Defaults to ``(0.9, 0.9)``.
        autocast_dtype (torch.dtype, optional): train under ``torch.autocast`` with this dtype
            (e.g. ``torch.bfloat16``). Defaults to ``None`` (float32).
        score_key (NestedKey): defaults to ``"cai_score"``.
        next_score_key (NestedKey): defaults to ``("next", "cai_score")``.
        next_observation_key (NestedKey): defaults to ``("next", "observation")``.
        end_key (NestedKey): episode ends (counted to follow the schedule). Defaults to
            ``("next", "done")``.
        update_priorities (bool): pass ``C(s_t)`` to ``replay_buffer.update_priority``.
            Defaults to ``False``.
        rescore_latest_episodes (int, optional): rescore only the transitions of (at least) the
            latest this many stored episodes after a training call, except on every
            ``full_rescore_every``-th call (the first included), which rescores the whole
            buffer. Older episodes keep the scores of their last rescoring. Defaults to
            ``None``: the whole buffer after every call (the authors' released configs).
        full_rescore_every (int): see ``rescore_latest_episodes``. Defaults to 1.
        progress (bool): tqdm bars for training and rescoring. Defaults to ``False``.
        seed (int): seeds the model batches. Defaults to 0.

    Examples:
        >>> import torch
        >>> from torchrl.data import LazyTensorStorage
        >>> from torchrl_oc.cai import CAIScorer, CAISchedule, CAITrainer
        >>> from torchrl_oc.data import GoalReachedReward, HERReplayBuffer
        >>> from torchrl_oc.envs import make_env
        >>> from torchrl_oc.modules import GaussianTransitionModel
        >>> from torchrl_oc.objectives import TransitionModelLoss
        >>> env = make_env("FetchPush")
        >>> model = GaussianTransitionModel(25, 4, 3, num_cells=32, depth=2)
        >>> rb = HERReplayBuffer(GoalReachedReward(), storage=LazyTensorStorage(1000))
        >>> cai = CAITrainer(
        ...     TransitionModelLoss(model, target_scale=50.0),
        ...     CAIScorer(model, env.action_spec, num_samples=8),
        ...     rb,
        ...     schedule=CAISchedule(warmup_episodes=2, train_every=1),
        ...     batch_size=16,
        ... )
        >>> for _ in range(3):  # Fetch episodes end (truncated) after 50 steps
        ...     _ = cai.extend(env.rollout(50))
        >>> cai.episodes, cai.train_calls, cai.model_steps, len(rb)  # 50 x 8, then 50 x 2 steps
        (3, 2, 500, 150)
        >>> bool((rb.storage[:]["cai_score"] != 0).all())
        True
        >>> env.close()
    """

    def __init__(
        self,
        loss_module: LossModule,
        scorer: CAIScorer,
        replay_buffer: ReplayBuffer,
        *,
        schedule: CAISchedule | None = None,
        batch_size: int = 500,
        lr: float = 8e-4,
        betas: tuple[float, float] = (0.9, 0.9),
        autocast_dtype: torch.dtype | None = None,
        score_key: NestedKey = "cai_score",
        next_score_key: NestedKey = ("next", "cai_score"),
        next_observation_key: NestedKey = ("next", "observation"),
        end_key: NestedKey = ("next", "done"),
        update_priorities: bool = False,
        rescore_latest_episodes: int | None = None,
        full_rescore_every: int = 1,
        progress: bool = False,
        seed: int = 0,
    ) -> None:
        if not isinstance(scorer, CAIScorer) or not scorer.single:
            raise TypeError(
                "scorer must be a CAIScorer of a single model (the model trained by loss_module)."
            )
        if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
            raise ValueError(f"batch_size must be a positive int, got {batch_size!r}.")
        for name, value in (
            ("rescore_latest_episodes", rescore_latest_episodes),
            ("full_rescore_every", full_rescore_every),
        ):
            if value is None and name == "rescore_latest_episodes":
                continue
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}.")
        if full_rescore_every > 1 and rescore_latest_episodes is None:
            raise ValueError(
                f"full_rescore_every={full_rescore_every} needs rescore_latest_episodes (what the "
                "other calls rescore); without it every call rescores the whole buffer."
            )
        self.loss_module = loss_module
        self.scorer = scorer
        self.replay_buffer = replay_buffer
        self.schedule = CAISchedule.reference() if schedule is None else schedule
        self.batch_size = batch_size
        self.autocast_dtype = autocast_dtype
        self.score_key = score_key
        self.next_score_key = next_score_key
        self.next_observation_key = next_observation_key
        self.end_key = end_key
        self.update_priorities = update_priorities
        self.rescore_latest_episodes = rescore_latest_episodes
        self.full_rescore_every = full_rescore_every
        self.progress = progress
        params = list(loss_module.parameters())
        self.optimizer = torch.optim.Adam(
            params, lr=lr, betas=tuple(betas), fused=all(p.device.type == "cpu" for p in params)
        )
        self.generator = torch.Generator().manual_seed(seed)
        self.episodes = 0
        self.train_calls = 0
        self.model_steps = 0
        self.history: list[dict[str, Any]] = []
        self._recent: collections.deque = collections.deque()  # (indices, episodes ended)
        self._latest: collections.deque = collections.deque()  # the same, for rescoring

    @property
    def model_trained(self) -> bool:
        """Whether the model has had a training call (before that, scores are zero)."""
        return self.train_calls > 0

    # -- scoring ---------------------------------------------------------------------------

    def _score(self, observation: torch.Tensor) -> torch.Tensor:
        if not self.model_trained:
            return torch.zeros(*observation.shape[:-1], 1)
        scores = self.scorer.score(observation)[self.scorer.out_key]
        if not torch.isfinite(scores).all():
            raise NonFiniteError(
                f"CAITrainer: the model gave non-finite CAI scores for "
                f"{int((~torch.isfinite(scores)).sum())} of {scores.numel()} states (after "
                f"{self.train_calls} training calls, {self.model_steps} steps); the model has "
                "diverged: resume from an earlier checkpoint, with fp32 or a lower lr. Nothing "
                "was stored or rescored."
            )
        return scores

    def score(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write ``C(s_t)`` and ``C(s_{t+1})`` into ``tensordict`` (any batch shape)."""
        obs = tensordict.get(self.scorer.observation_key)
        tensordict.set(self.score_key, self._score(obs))
        tensordict.set(self.next_score_key, self._score(tensordict.get(self.next_observation_key)))
        return tensordict

    def rescore(self, index: torch.Tensor | None = None) -> dict[str, float]:
        """Rescore stored transitions in place (and the sampler's priorities).

        Args:
            index (torch.Tensor, optional): the storage indices to rescore. Defaults to every
                stored transition.
        """
        start = time.perf_counter()
        storage = self.replay_buffer.storage
        n = len(storage)
        view = storage[:n]
        obs = view.get(self.scorer.observation_key)
        next_obs = view.get(self.next_observation_key)
        if index is not None:
            index = torch.unique(index.reshape(-1))  # sorted
            obs, next_obs = obs[index], next_obs[index]
        m = len(obs)
        bar = tqdm(total=m, desc="rescore", disable=not self.progress, leave=False)
        scores = torch.empty(m, 1)
        chunk = 16384
        for s in range(0, m, chunk):
            scores[s : s + chunk] = self._score(obs[s : s + chunk])
            bar.update(min(chunk, m - s))
        bar.close()
        # C(s_{t+1}) is C of the next stored state wherever that is the same observation
        next_scores = torch.empty(m, 1)
        same = torch.zeros(m, dtype=torch.bool)
        same[:-1] = (next_obs[:-1] == obs[1:]).all(-1)
        if index is not None:
            same[:-1] &= index[1:] == index[:-1] + 1
        next_scores[:-1] = scores[1:]
        if (~same).any():
            next_scores[~same] = self._score(next_obs[~same])
        # every score is computed (and checked finite) before anything is written
        score_dtype = view.get(self.score_key).dtype
        next_dtype = view.get(self.next_score_key).dtype
        if index is None:
            view.set_(self.score_key, scores.to(score_dtype))
            view.set_(self.next_score_key, next_scores.to(next_dtype))
        else:
            view.set_at_(self.score_key, scores.to(score_dtype), index)
            view.set_at_(self.next_score_key, next_scores.to(next_dtype), index)
        if self.update_priorities:
            # scores are divergences (>= 0); the clamp removes rounding below 0
            where = torch.arange(n) if index is None else index
            self.replay_buffer.update_priority(where, scores.reshape(-1).clamp_min(0))
        return {
            "rescored": m,
            "scored_states": m + int((~same).sum()),
            "rescore_s": time.perf_counter() - start,
        }

    def _rescore_index(self) -> torch.Tensor | None:
        """What the training call just made rescores: ``None`` (everything) or indices."""
        if self.rescore_latest_episodes is None:
            return None
        if (self.train_calls - 1) % self.full_rescore_every == 0:
            return None
        return torch.cat([i for i, _ in self._latest])

    # -- storing ---------------------------------------------------------------------------

    def extend(self, tensordict: TensorDictBase) -> torch.Tensor:
        """Score a collected batch, store it, and train / rescore when the schedule says so.

        The batch gets ``score_key`` / ``next_score_key`` and is stored without autograd history
        (a rollout outside ``torch.no_grad`` carries the policy's graph in its actions).

        Returns:
            torch.Tensor: the storage indices written.
        """
        self.score(tensordict)
        ended = int(tensordict.get(self.end_key).sum())
        with torch.no_grad():
            index = self.replay_buffer.extend(tensordict)
        if self.update_priorities:
            scores = tensordict.get(self.score_key).reshape(-1).clamp_min(0)
            self.replay_buffer.update_priority(index, scores)
        _push(self._recent, index, ended, self.schedule.train_every)
        if self.rescore_latest_episodes is not None:
            _push(self._latest, index, ended, self.rescore_latest_episodes)
        due = None
        for episode in range(self.episodes, self.episodes + ended):
            train, steps, p_recent = self.schedule.at(episode)
            if train:
                due = (episode, steps, p_recent)
        self.episodes += ended
        if due is not None:
            episode, steps, p_recent = due
            record = {"episode": episode, **self.train(steps, p_recent)}
            part = self._rescore_index()
            record.update(self.rescore(part), rescore_full=part is None)
            self.history.append(record)
        return index

    def __call__(self, batch: TensorDictBase) -> TensorDictBase:
        """Trainer-hook form of :meth:`extend` (``"batch_process"``): returns the batch."""
        self.extend(batch)
        return batch

    # -- training --------------------------------------------------------------------------

    def _draw(self, n: int, p_recent: float) -> torch.Tensor:
        size = len(self.replay_buffer.storage)
        n_recent = int(round(n * p_recent)) if p_recent > 0 else 0
        idx = torch.randint(size, (n - n_recent,), generator=self.generator)
        if n_recent:
            recent = torch.cat([i for i, _ in self._recent])
            pick = torch.randint(recent.numel(), (n_recent,), generator=self.generator)
            idx = torch.cat([idx, recent[pick]])
        return idx

    def train(self, steps: int, p_recent: float = 0.0) -> dict[str, float]:
        """Take ``steps`` Adam steps on batches of stored transitions.

        Returns:
            dict: ``steps``, ``nll_first`` / ``nll_last`` (mean loss of the first / last 10 % of
            the steps) and ``train_s``.

        Raises:
            NonFiniteError: (a ``ValueError``) the stored data holds NaN / inf (nothing is
                trained), or the loss becomes non-finite (the model, optimiser and RNG are
                restored to before the call).
        """
        start = time.perf_counter()
        storage = self.replay_buffer.storage
        data = storage[: len(storage)].select(*self.loss_module.in_keys)
        for key, value in data.items(True, True):
            if value.is_floating_point() and not torch.isfinite(value).all():
                bad = (~torch.isfinite(value)).reshape(len(data), -1).any(-1).nonzero()
                raise NonFiniteError(
                    f"CAITrainer.train: the stored {key!r} holds NaN or inf values (at storage "
                    f"indices {bad[:5, 0].tolist()}...); the model was not trained. Check the "
                    "env's observations (MuJoCo swallows NaN actions) before storing them."
                )
        saved = self._snapshot()
        autocast = (
            torch.autocast("cpu", dtype=self.autocast_dtype)
            if self.autocast_dtype is not None
            else contextlib.nullcontext()
        )
        losses = torch.empty(steps)
        self.loss_module.train()
        for step in tqdm(range(steps), desc="cai model", disable=not self.progress, leave=False):
            batch = data[self._draw(self.batch_size, p_recent)]
            with autocast:
                loss = self.loss_module(batch)["loss_transition"]
            if not torch.isfinite(loss):
                self._restore(saved)
                raise NonFiniteError(
                    f"CAITrainer.train: the model loss became {float(loss.detach())} at step {step + 1} "
                    f"of {steps} (training call {self.train_calls + 1}); the model, optimiser "
                    "and RNG are restored to before this call. Resume from the last checkpoint "
                    "with fp32 (no autocast) or a lower learning rate."
                )
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.optimizer.step()
            losses[step] = loss.detach().float()
        self.loss_module.eval()
        self.train_calls += 1
        self.model_steps += steps
        tenth = max(1, steps // 10)
        return {
            "steps": steps,
            "nll_first": float(losses[:tenth].mean()) if steps else float("nan"),
            "nll_last": float(losses[-tenth:].mean()) if steps else float("nan"),
            "train_s": time.perf_counter() - start,
        }

    def _snapshot(self) -> dict[str, Any]:
        return {
            "loss_module": copy.deepcopy(self.loss_module.state_dict()),
            "optimizer": copy.deepcopy(self.optimizer.state_dict()),
            "generator": self.generator.get_state(),
            "training": self.loss_module.training,
        }

    def _restore(self, saved: dict[str, Any]) -> None:
        self.loss_module.load_state_dict(saved["loss_module"])
        self.optimizer.load_state_dict(saved["optimizer"])
        self.generator.set_state(saved["generator"])
        self.loss_module.train(saved["training"])

    # -- checkpointing and hooks -----------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        return {
            "loss_module": self.loss_module.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "generator": self.generator.get_state(),
            "episodes": self.episodes,
            "train_calls": self.train_calls,
            "model_steps": self.model_steps,
            "history": list(self.history),
            "recent": list(self._recent),
            "latest": list(self._latest),
        }

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.loss_module.load_state_dict(state_dict["loss_module"])
        self.optimizer.load_state_dict(state_dict["optimizer"])
        self.generator.set_state(state_dict["generator"])
        self.episodes = state_dict["episodes"]
        self.train_calls = state_dict["train_calls"]
        self.model_steps = state_dict["model_steps"]
        self.history = list(state_dict["history"])
        self._recent = collections.deque(state_dict["recent"])
        self._latest = collections.deque(state_dict.get("latest", ()))

    def register(self, trainer, name: str = "cai_trainer") -> None:
        """Add this hook to a :class:`torchrl.trainers.Trainer` as a ``"batch_process"`` op."""
        trainer.register_op("batch_process", self)
        trainer.register_module(name, self)


def _push(window: collections.deque, index: torch.Tensor, ended: int, episodes: int) -> None:
    """Append a stored batch and drop the oldest ones while the rest holds ``episodes`` ends."""
    window.append((index.reshape(-1).clone(), ended))
    while len(window) > 1 and sum(e for _, e in list(window)[1:]) >= episodes:
        window.popleft()
