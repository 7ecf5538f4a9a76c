"""Held-out checks of an online CAI model, one row per model-training call.

An RL run with causal action influence (Seitzer, Schölkopf & Martius 2021,
https://arxiv.org/abs/2106.03443) trains its transition model on its own replay data, so
whether the model detects influence depends on what the agent collected. After each training
call of a :class:`~torchrl_oc.cai.trainer.CAITrainer`, :class:`CAICallDiagnostics` measures,
on a fixed set of labelled transitions that the agent never sees
(:func:`~torchrl_oc.cai.datasets.make_fetch_detection_data`):

- the detection AUC and AP of ``C(s_t)`` against the counterfactual control labels, on all
  held-out transitions and on the random-action ones alone;
- the model's held-out loss (``loss_module``, e.g. the Gaussian NLL of
  :class:`~torchrl_oc.objectives.transition.TransitionModelLoss`), on all held-out
  transitions and on the random-action ones;
- the share of stored episodes in which the object moved (its final achieved goal more than
  ``move_threshold`` from its first), over the whole buffer and over the latest episodes.

It scores with its own seeded :class:`~torchrl_oc.cai.scorer.CAIScorer` on the same model,
re-seeded at every call, under ``torch.no_grad`` and with the model in eval mode: the run's own
random streams and weights are untouched, so a run with diagnostics trains exactly as one
without.

Examples:
    >>> import torch
    >>> from torchrl.data import LazyTensorStorage
    >>> from torchrl_oc.cai import CAICallDiagnostics, CAIScorer, CAISchedule, CAITrainer
    >>> from torchrl_oc.cai.datasets import make_fetch_detection_data
    >>> from torchrl_oc.data import GoalReachedReward, HERReplayBuffer
    >>> from torchrl_oc.envs import make_env
    >>> from torchrl_oc.modules import GaussianTransitionModel
    >>> from torchrl_oc.objectives import TransitionModelLoss
    >>> env = make_env("FetchPush")
    >>> model = GaussianTransitionModel(25, 4, 3, num_cells=32, depth=2)
    >>> loss = TransitionModelLoss(model, target_scale=50.0)
    >>> rb = HERReplayBuffer(GoalReachedReward(), storage=LazyTensorStorage(1000))
    >>> cai = CAITrainer(loss, CAIScorer(model, env.action_spec, num_samples=8), rb,
    ...                  schedule=CAISchedule(warmup_episodes=2, train_every=1), batch_size=16)
    >>> held_out = make_fetch_detection_data("FetchPush", num_random_episodes=1,
    ...                                      num_scripted_episodes=1, max_steps=50)
    >>> check = CAICallDiagnostics(held_out, model, loss, env.action_spec, num_samples=8)
    >>> for _ in range(2):
    ...     _ = cai.extend(env.rollout(50))
    >>> row = check(cai)
    >>> row["episode"], row["model_steps"], 0.0 <= row["auc"] <= 1.0, row["buffer_episodes"]
    (1, 400, True, 2)
    >>> env.close()
"""

from __future__ import annotations

import contextlib
import time
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.data import TensorSpec
from torchrl.objectives.common import LossModule

from torchrl_oc.cai.datasets import make_fetch_detection_data
from torchrl_oc.cai.evaluation import evaluate_influence_detection
from torchrl_oc.cai.scorer import CAIScorer

__all__ = ["CALL_COLUMNS", "CAICallDiagnostics", "load_or_make_held_out"]

CALL_COLUMNS = (
    "episode",
    "train_call",
    "steps",
    "model_steps",
    "auc",
    "ap",
    "auc_random",
    "ap_random",
    "held_out_nll",
    "held_out_nll_random",
    "train_nll_first",
    "train_nll_last",
    "buffer_episodes",
    "buffer_object_moved",
    "recent_object_moved",
    "train_s",
    "rescore_s",
    "diagnostics_s",
)
"""The columns of one row of :class:`CAICallDiagnostics` (``cai_calls.csv`` of the example)."""


def load_or_make_held_out(
    path: str | Path,
    env_name: str = "FetchPickAndPlace",
    *,
    episodes: int = 30,
    max_steps: int = 50,
    seed: int = 10**7,
    progress: bool = False,
) -> TensorDictBase:
    """Labelled held-out transitions, read from ``path`` or made and saved there.

    ``episodes`` random and ``episodes`` scripted episodes of
    :func:`~torchrl_oc.cai.datasets.make_fetch_detection_data`, flattened to ``[E * T]``. The
    global torch RNG is left as it was, so making the set does not change the run that asks
    for it. A saved set made with other settings is refused.

    Raises:
        ValueError: the saved set's settings differ, or the labels hold a single class.
    """
    path = Path(path)
    settings = {"env": env_name, "episodes": episodes, "max_steps": max_steps, "seed": seed}
    if path.exists():
        saved = torch.load(path, weights_only=False)
        if saved["settings"] != settings:
            raise ValueError(
                f"{path} holds a held-out set made with {saved['settings']}, not {settings}: "
                "delete it (it is rebuilt) or pass the saved settings."
            )
        return saved["data"]
    with torch.random.fork_rng(devices=[]):
        data = make_fetch_detection_data(
            env_name,
            num_random_episodes=episodes,
            num_scripted_episodes=episodes,
            max_steps=max_steps,
            seed=seed,
            progress=progress,
        ).reshape(-1)
    labels = data["next", "control"]
    if bool(labels.all()) or not bool(labels.any()):
        raise ValueError(
            f"the held-out set of {episodes} + {episodes} {env_name} episodes has a single "
            "control class; ask for more episodes."
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save({"settings": settings, "data": data}, tmp)
    tmp.replace(path)
    return data


class CAICallDiagnostics:
    """Detection, held-out loss and buffer contents of a CAI model after a training call.

    Args:
        held_out (TensorDictBase): labelled transitions (any batch shape) with the model's
            input keys, ``label_key`` and, optionally, ``scripted_key`` (e.g. from
            :func:`load_or_make_held_out`).
        model (TensorDictModuleBase): the transition model being trained.
        loss_module (LossModule): its training loss; ``loss_key`` of its output is reported
            as the held-out loss.
        action_spec (TensorSpec): the env's action spec (the scorer's candidate actions).

    Keyword Args:
        num_samples (int): K, candidate actions per state. Defaults to 32.
        autocast_dtype (torch.dtype, optional): scoring precision. Defaults to ``None`` (fp32).
        seed (int): the scorer's seed, the same at every call. Defaults to 0.
        label_key (NestedKey): defaults to ``("next", "control")``.
        scripted_key (NestedKey): marks scripted episodes (the rest count as random).
            Defaults to ``"scripted"``.
        loss_key (str): defaults to ``"loss_transition"``.
        achieved_goal_key (NestedKey): the object position in stored transitions. Defaults to
            ``"achieved_goal"``.
        next_achieved_goal_key (NestedKey): defaults to ``("next", "achieved_goal")``.
        end_key (NestedKey): episode ends in the buffer. Defaults to ``("next", "done")``.
        move_threshold (float): displacement that counts as moved. Defaults to 0.05.
    """

    def __init__(
        self,
        held_out: TensorDictBase,
        model: TensorDictModuleBase,
        loss_module: LossModule,
        action_spec: TensorSpec,
        *,
        num_samples: int = 32,
        autocast_dtype: torch.dtype | None = None,
        seed: int = 0,
        label_key: NestedKey = ("next", "control"),
        scripted_key: NestedKey = "scripted",
        loss_key: str = "loss_transition",
        achieved_goal_key: NestedKey = "achieved_goal",
        next_achieved_goal_key: NestedKey = ("next", "achieved_goal"),
        end_key: NestedKey = ("next", "done"),
        move_threshold: float = 0.05,
    ) -> None:
        self.held_out = held_out.reshape(-1)
        if label_key not in self.held_out.keys(True, True):
            raise KeyError(f"the held-out data has no label {label_key!r}.")
        self.model = model
        self.loss_module = loss_module
        self.seed = seed
        self.scorer = CAIScorer(
            model, action_spec, num_samples=num_samples, autocast_dtype=autocast_dtype, seed=seed
        )
        self.label_key = label_key
        self.loss_key = loss_key
        self.achieved_goal_key = achieved_goal_key
        self.next_achieved_goal_key = next_achieved_goal_key
        self.end_key = end_key
        self.move_threshold = move_threshold
        scripted = self.held_out.get(scripted_key, None)
        self._random = None if scripted is None else ~scripted.reshape(-1).bool()
        self._inputs = self.held_out.select(*loss_module.in_keys, strict=False)

    def _detection(self, scores: torch.Tensor, mask: torch.Tensor | None) -> dict[str, float]:
        data = self.held_out.select(self.label_key).set("cai_score", scores)
        if mask is not None:
            data = data[mask]
        labels = data.get(self.label_key)
        if bool(labels.all()) or not bool(labels.any()):
            return {"auc": float("nan"), "ap": float("nan")}
        m = evaluate_influence_detection(data, {"cai": "cai_score"}, label_key=self.label_key)
        return {"auc": m["cai"]["auc"], "ap": m["cai"]["ap"]}

    def object_moved(self, replay_buffer, last_episodes: int | None = None) -> tuple[int, float]:
        """``(episodes, share moved)`` of the stored episodes (the latest ``last_episodes``)."""
        storage = replay_buffer.storage
        n = len(storage)
        if n == 0:
            return 0, float("nan")
        view = storage[:n]
        done = view.get(self.end_key).reshape(n, -1).any(-1)
        done[-1] = True
        ends = done.nonzero().squeeze(-1)
        starts = torch.cat([ends.new_zeros(1), ends[:-1] + 1])
        if last_episodes is not None:
            starts, ends = starts[-last_episodes:], ends[-last_episodes:]
        first = view.get(self.achieved_goal_key)[starts]
        last = view.get(self.next_achieved_goal_key)[ends]
        moved = torch.linalg.vector_norm(last - first, dim=-1) > self.move_threshold
        return int(ends.numel()), float(moved.float().mean())

    @torch.no_grad()
    def __call__(self, trainer, last_episodes: int | None = None) -> dict[str, Any]:
        """One row (:data:`CALL_COLUMNS`) for ``trainer``'s latest training call.

        Args:
            trainer (CAITrainer): the trainer after a call (its ``history[-1]`` is reported).
            last_episodes (int, optional): how many of the latest stored episodes
                ``recent_object_moved`` covers. Defaults to the schedule's ``train_every``.
        """
        start = time.perf_counter()
        if not trainer.history:
            raise RuntimeError("CAICallDiagnostics: the trainer has had no training call yet.")
        record = trainer.history[-1]
        modes = [(m, m.training) for m in (self.model, self.loss_module)]
        self.loss_module.eval()
        self.model.eval()
        self.scorer.generator.manual_seed(self.seed)
        dtype = self.scorer.autocast_dtype
        autocast = (
            torch.autocast("cpu", dtype=dtype) if dtype is not None else contextlib.nullcontext()
        )
        try:
            scores = self.scorer.score(self.held_out.get(self.scorer.observation_key))
            scores = scores[self.scorer.out_key].float()
            with autocast:
                nll = float(self.loss_module(self._inputs.clone())[self.loss_key].float())
                nll_random = float("nan")
                if self._random is not None and bool(self._random.any()):
                    out = self.loss_module(self._inputs[self._random].clone())
                    nll_random = float(out[self.loss_key].float())
        finally:
            for module, mode in reversed(modes):
                module.train(mode)
        overall = self._detection(scores, None)
        random = (
            self._detection(scores, self._random)
            if self._random is not None
            else {"auc": float("nan"), "ap": float("nan")}
        )
        window = trainer.schedule.train_every if last_episodes is None else last_episodes
        episodes, moved = self.object_moved(trainer.replay_buffer)
        _, recent = self.object_moved(trainer.replay_buffer, window)
        return {
            "episode": record["episode"],
            "train_call": trainer.train_calls,
            "steps": record["steps"],
            "model_steps": trainer.model_steps,
            "auc": overall["auc"],
            "ap": overall["ap"],
            "auc_random": random["auc"],
            "ap_random": random["ap"],
            "held_out_nll": nll,
            "held_out_nll_random": nll_random,
            "train_nll_first": record.get("nll_first", float("nan")),
            "train_nll_last": record.get("nll_last", float("nan")),
            "buffer_episodes": episodes,
            "buffer_object_moved": moved,
            "recent_object_moved": recent,
            "train_s": record.get("train_s", float("nan")),
            "rescore_s": record.get("rescore_s", float("nan")),
            "diagnostics_s": time.perf_counter() - start,
        }
