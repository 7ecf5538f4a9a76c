"""Causal action influence (CAI) scoring of states with a learned transition model.

For every state ``s`` the scorer draws K actions uniformly from the action box, asks the
transition model for ``p_k = p(s'_j | s, a_k)`` and writes
``C_j(s) ~= 1/K sum_i KL(p_i || 1/K sum_k p_k)`` (Seitzer, Schölkopf & Martius 2021, eq. 4,
https://arxiv.org/abs/2106.03443), with the KL approximated as in :mod:`torchrl_oc.cai.kl`.
"""

from __future__ import annotations

import contextlib
from collections.abc import Mapping
from typing import Literal

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import nn
from torchrl.data import Bounded, TensorSpec

from torchrl_oc.cai.kl import gaussian_entropy, kl_to_mixture

__all__ = ["CAIScorer"]


def _as_tuple(key: NestedKey) -> tuple[str, ...]:
    return (key,) if isinstance(key, str) else tuple(key)


def _join(key: NestedKey, name: str) -> tuple[str, ...]:
    return (*_as_tuple(key), name)


class CAIScorer(TensorDictModuleBase):
    """Write the causal action influence ``C(s)`` of the agent on an entity for every state.

    Implements the CAI estimator of Seitzer, Schölkopf & Martius, "Causal Influence Detection for
    Improving Efficiency in Reinforcement Learning", NeurIPS 2021,
    https://arxiv.org/abs/2106.03443 (eq. 4)::

        C(s) ~= 1/K sum_i KL( p(s'|s, a_i) || 1/K sum_k p(s'|s, a_k) ),   a_k ~ U(action box)

    with the Gaussian-vs-mixture KL of Durrieu, Thiran & Kelly (2012)
    (:func:`~torchrl_oc.cai.kl.kl_to_mixture`). Scores are not clipped.

    The scorer reads ``observation_key`` ``[*B, obs_dim]`` (any batch shape), flattens it, and
    processes the states in chunks of ``chunk_size`` (all K actions of a chunk in one batched model
    call; no Python loop over states or actions), under ``torch.inference_mode`` and with the
    model(s) temporarily in eval mode. It writes

    - ``out_key`` ``[*B, 1]`` float32: the score (``(group_key, name)`` for each model of a dict);
    - optionally ``entropy_key`` ``[*B, 1]``: the estimate ``H(S'|s) = C(s) + 1/K sum_k H(p_k)``
      (from ``I(S';A|s) = H(S'|s) - H(S'|A, s)``), an "entropy baseline" for detection;
    - optionally ``candidates_key`` ``[*B, K, act_dim]`` (the sampled actions, shared by all
      models) and ``candidate_scores_key`` ``[*B, K]`` (per-action ``KL_i``); ``argmax`` over K
      gives the causal exploration action.

    The model is a :class:`~torchrl_oc.modules.transition_model.GaussianTransitionModel` (called
    through its tensor method ``loc_scale``) or any tensordict module reading an observation and
    an action and writing a mean and a standard deviation (``in_keys[:2]``, ``out_keys[:2]``).
    A dict ``{name: model}`` scores several entities from the same candidate actions.

    Invalid input (wrong observation size, NaN/inf observations) raises a ``ValueError`` before
    anything is written.

    Args:
        model (TensorDictModuleBase or dict of them): the transition model(s).
        action_spec (Bounded): the action box (e.g. ``env.action_spec``); actions are drawn
            uniformly in ``[low, high]``.

    Keyword Args:
        num_samples (int): K, candidate actions per state. Defaults to 64 (paper's detection
            study; the RL configurations use 32).
        chunk_size (int): states per batched model call (``chunk_size * K`` rows); bounds the
            memory (scoring 100k states adds ~20-40 MiB at the default) and keeps activations in
            cache. Defaults to 128, the fastest on a 2-core CPU (see
            ``benchmarks/results/cai_scoring_speed.json``); use thousands on a GPU.
        observation_key (NestedKey): defaults to ``"observation"``.
        out_key (NestedKey): score key for a single model. Defaults to ``"cai_score"``.
        group_key (NestedKey): for a dict of models, scores go to ``(group_key, name)``.
            Defaults to ``"cai"``.
        entropy_key (NestedKey, optional): where to write the entropy estimate (``(entropy_key,
            name)`` for a dict). Defaults to ``None`` (not computed).
        write_candidates (bool): also write the candidate actions and their per-action scores.
            Defaults to ``False``.
        candidates_key (NestedKey): defaults to ``"cai_candidates"``.
        candidate_scores_key (NestedKey): defaults to ``"cai_candidate_scores"``
            (``(candidate_scores_key, name)`` for a dict).
        autocast_dtype (torch.dtype, optional): run the model under ``torch.autocast`` with this
            dtype (e.g. ``torch.bfloat16``: much faster on CPUs with AMX); the KL math stays
            float32. Defaults to ``None`` (float32 throughout).
        kl_method (str): ``"average"`` (default), ``"variational"`` or ``"product"``.
        kl_chunk_size (int, optional): states per block of the pairwise ``[K, K]`` KL terms
            (small blocks stay in cache). Defaults to 256.
        generator (torch.Generator, optional): RNG for the candidate actions. With a CPU generator
            the candidates (hence the scores) do not depend on ``chunk_size`` or batch layout.
        seed (int, optional): shortcut for ``generator=torch.Generator().manual_seed(seed)``.
            The generator advances with every call, so scoring the same states twice draws new
            candidates; to repeat a score exactly, build the scorer again with the same seed.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> from torchrl_oc.modules.transition_model import GaussianTransitionModel
        >>> model = GaussianTransitionModel(25, 4, 3, num_cells=32, depth=2)
        >>> scorer = CAIScorer(model, Bounded(-1.0, 1.0, shape=(4,)), num_samples=16, seed=0,
        ...                    write_candidates=True)
        >>> td = TensorDict({"observation": torch.randn(5, 8, 25)}, [5, 8])
        >>> td = scorer(td)
        >>> td["cai_score"].shape, td["cai_candidates"].shape, td["cai_candidate_scores"].shape
        (torch.Size([5, 8, 1]), torch.Size([5, 8, 16, 4]), torch.Size([5, 8, 16]))
        >>> best_action = td["cai_candidates"].gather(
        ...     -2, td["cai_candidate_scores"].argmax(-1)[..., None, None].expand(5, 8, 1, 4)
        ... ).squeeze(-2)
        >>> best_action.shape
        torch.Size([5, 8, 4])
    """

    def __init__(
        self,
        model: TensorDictModuleBase | Mapping[str, TensorDictModuleBase],
        action_spec: TensorSpec,
        *,
        num_samples: int = 64,
        chunk_size: int = 128,
        observation_key: NestedKey = "observation",
        out_key: NestedKey = "cai_score",
        group_key: NestedKey = "cai",
        entropy_key: NestedKey | None = None,
        write_candidates: bool = False,
        candidates_key: NestedKey = "cai_candidates",
        candidate_scores_key: NestedKey = "cai_candidate_scores",
        autocast_dtype: torch.dtype | None = None,
        kl_method: Literal["average", "variational", "product"] = "average",
        kl_chunk_size: int | None = 256,
        generator: torch.Generator | None = None,
        seed: int | None = None,
    ) -> None:
        super().__init__()
        if not isinstance(num_samples, int) or num_samples < 1:
            raise ValueError(f"num_samples must be a positive int, got {num_samples!r}.")
        if not isinstance(chunk_size, int) or chunk_size < 1:
            raise ValueError(f"chunk_size must be a positive int, got {chunk_size!r}.")
        if kl_method not in ("average", "variational", "product"):
            raise ValueError(
                f"kl_method must be 'average', 'variational' or 'product', got {kl_method!r}."
            )
        if generator is not None and seed is not None:
            raise ValueError("Pass either generator or seed, not both.")
        if isinstance(model, Mapping):
            if not model:
                raise ValueError("The dict of models is empty: pass at least one model.")
            self.single = False
            self.models = nn.ModuleDict(dict(model))
        else:
            self.single = True
            self.models = nn.ModuleDict({"model": model})

        low, high = self._box(action_spec)
        self.action_dim = low.shape[-1]
        for name, m in self.models.items():
            m_act = getattr(m, "action_dim", None)
            if m_act is not None and m_act != self.action_dim:
                raise ValueError(
                    f"Model {name!r} expects actions of size {m_act}, but the action spec has "
                    f"size {self.action_dim}. Pass the action spec of the env the model was "
                    "trained on."
                )
        self.register_buffer("action_low", low)
        self.register_buffer("action_range", high - low)

        self.num_samples = num_samples
        self.chunk_size = chunk_size
        self.kl_method = kl_method
        self.kl_chunk_size = kl_chunk_size
        self.autocast_dtype = autocast_dtype
        self.generator = torch.Generator().manual_seed(seed) if seed is not None else generator
        self.observation_key = observation_key
        self.out_key = out_key
        self.group_key = group_key
        self.entropy_key = entropy_key
        self.write_candidates = write_candidates
        self.candidates_key = candidates_key
        self.candidate_scores_key = candidate_scores_key

        self.in_keys = [observation_key]
        out_keys: list[NestedKey] = []
        for name in self.models:
            out_keys.append(self._key(out_key, group_key, name))
            if entropy_key is not None:
                out_keys.append(self._key(entropy_key, entropy_key, name))
            if write_candidates:
                out_keys.append(self._key(candidate_scores_key, candidate_scores_key, name))
        if write_candidates:
            out_keys.append(candidates_key)
        self.out_keys = out_keys

    def _key(self, single_key: NestedKey, group: NestedKey, name: str) -> NestedKey:
        return single_key if self.single else _join(group, name)

    @staticmethod
    def _box(action_spec: TensorSpec) -> tuple[torch.Tensor, torch.Tensor]:
        if not isinstance(action_spec, Bounded) or not action_spec.dtype.is_floating_point:
            raise ValueError(
                f"CAIScorer samples actions uniformly from a continuous box and needs a Bounded "
                f"(continuous) action spec, got {type(action_spec).__name__}"
                f"{'' if action_spec is None else f' with dtype {action_spec.dtype}'}. "
                "Pass env.action_spec of a continuous-action env (e.g. Bounded(low, high, shape))."
            )
        if len(action_spec.shape) == 0:
            raise ValueError("The action spec must have a last (action) dimension, got shape ().")
        act_dim = action_spec.shape[-1]
        low = action_spec.space.low.detach().to(torch.float32).expand(action_spec.shape)
        high = action_spec.space.high.detach().to(torch.float32).expand(action_spec.shape)
        low, high = low.reshape(-1, act_dim), high.reshape(-1, act_dim)
        if not (
            torch.equal(low, low[:1].expand_as(low)) and torch.equal(high, high[:1].expand_as(high))
        ):
            raise ValueError(
                "The action spec has leading (batch) dims with different bounds per entry; pass "
                "the spec of a single env (one box)."
            )
        low, high = low[0].clone(), high[0].clone()
        if not (torch.isfinite(low).all() and torch.isfinite(high).all()) or (high < low).any():
            raise ValueError(
                f"The action box must be finite with low <= high, got low={low}, high={high}."
            )
        return low, high

    def _check_observation(self, obs: torch.Tensor) -> None:
        if obs.ndim == 0:
            raise ValueError(
                f"Observation {self.observation_key!r} must have shape [*B, obs_dim], got a scalar."
            )
        for name, m in self.models.items():
            obs_dim = getattr(m, "observation_dim", None)
            if obs_dim is not None and obs.shape[-1] != obs_dim:
                raise ValueError(
                    f"Observation {self.observation_key!r} has last dim {obs.shape[-1]}, but model "
                    f"{name!r} expects {obs_dim}. Score the observation the model was trained on "
                    "(set observation_key) or rebuild the model with the right observation_dim."
                )
        if obs.is_floating_point() and not torch.isfinite(obs).all():
            raise ValueError(
                f"Observation {self.observation_key!r} contains NaN or inf values; CAI scores of "
                "such states are undefined. Filter or fix these states before scoring."
            )

    @staticmethod
    def _loc_scale(
        model: nn.Module, obs: torch.Tensor, action: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and std ``[n, K, D]`` for observations ``[n, 1, O]`` and actions ``[n, K, A]``."""
        if hasattr(model, "loc_scale"):
            return model.loc_scale(obs, action)
        n, k = action.shape[:2]
        obs_key = getattr(model, "observation_key", model.in_keys[0])
        act_key = getattr(model, "action_key", model.in_keys[1])
        td = TensorDict(
            {obs_key: obs.expand(n, k, obs.shape[-1]), act_key: action}, batch_size=[n, k]
        )
        td = model(td)
        return td.get(model.out_keys[0]), td.get(model.out_keys[1])

    def _sample_candidates(self, n: int, device: torch.device) -> torch.Tensor:
        shape = (n, self.num_samples, self.action_dim)
        if self.generator is not None:
            u = torch.rand(shape, generator=self.generator, device=self.generator.device)
            u = u.to(device)
        else:
            u = torch.rand(shape, device=device)
        return self.action_low.to(device) + self.action_range.to(device) * u

    def _score_chunk(self, obs: torch.Tensor) -> tuple[torch.Tensor, dict[str, dict]]:
        n = obs.shape[0]
        candidates = self._sample_candidates(n, obs.device)
        obs = obs.unsqueeze(-2)
        out = {}
        autocast = (
            torch.autocast(device_type=obs.device.type, dtype=self.autocast_dtype)
            if self.autocast_dtype is not None
            else contextlib.nullcontext()
        )
        for name, model in self.models.items():
            with autocast:
                loc, scale = self._loc_scale(model, obs, candidates)
            loc, scale = loc.float(), scale.float()
            kl = kl_to_mixture(loc, scale, self.kl_method, chunk_size=self.kl_chunk_size)
            res = {"score": kl.mean(-1)}
            if self.entropy_key is not None:
                res["entropy"] = res["score"] + gaussian_entropy(scale).mean(-1)
            if self.write_candidates:
                res["candidate_scores"] = kl
            out[name] = res
        return candidates, out

    def score(self, observation: torch.Tensor) -> dict[str, torch.Tensor]:
        """Score a tensor of observations ``[*B, obs_dim]`` without a tensordict.

        Returns:
            dict: keyed by output key (as in :attr:`out_keys`), each value ``[*B, 1]``
            (``[*B, K]`` / ``[*B, K, act_dim]`` for candidate scores / candidates).
        """
        self._check_observation(observation)
        batch = observation.shape[:-1]
        flat = observation.reshape(-1, observation.shape[-1])
        if not flat.is_floating_point():
            flat = flat.float()
        n_total = flat.shape[0]
        k, a = self.num_samples, self.action_dim
        # Outputs are allocated once (regular tensors, outside inference mode) and filled chunk
        # by chunk: nothing per chunk outlives its iteration, so memory stays flat.
        outputs: dict[str, dict[str, torch.Tensor]] = {}
        for name in self.models:
            outputs[name] = {"score": flat.new_empty(n_total, dtype=torch.float32)}
            if self.entropy_key is not None:
                outputs[name]["entropy"] = flat.new_empty(n_total, dtype=torch.float32)
            if self.write_candidates:
                outputs[name]["candidate_scores"] = flat.new_empty(n_total, k, dtype=torch.float32)
        candidates = (
            flat.new_empty(n_total, k, a, dtype=torch.float32) if self.write_candidates else None
        )
        modes = [m.training for m in self.models.values()]
        try:
            for m in self.models.values():
                m.eval()
            with torch.inference_mode():
                for start in range(0, n_total, self.chunk_size):
                    stop = min(start + self.chunk_size, n_total)
                    cand, res = self._score_chunk(flat[start:stop])
                    if candidates is not None:
                        candidates[start:stop].copy_(cand)
                    for name, values in res.items():
                        for what, value in values.items():
                            outputs[name][what][start:stop].copy_(value)
        finally:
            for m, mode in zip(self.models.values(), modes):
                m.train(mode)

        results: dict = {}
        for name, values in outputs.items():
            results[self._key(self.out_key, self.group_key, name)] = values["score"].reshape(
                *batch, 1
            )
            if self.entropy_key is not None:
                results[self._key(self.entropy_key, self.entropy_key, name)] = values[
                    "entropy"
                ].reshape(*batch, 1)
            if self.write_candidates:
                results[self._key(self.candidate_scores_key, self.candidate_scores_key, name)] = (
                    values["candidate_scores"].reshape(*batch, k)
                )
        if candidates is not None:
            results[self.candidates_key] = candidates.reshape(*batch, k, a)
        return results

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Score every state of ``tensordict`` and write the outputs (see class docstring)."""
        obs = tensordict.get(self.observation_key)
        for key, value in self.score(obs).items():
            tensordict.set(key, value)
        return tensordict
