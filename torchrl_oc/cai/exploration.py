"""Causal action exploration (CAI-act): explore with the actions of highest causal influence.

Seitzer, Schölkopf & Martius 2021, https://arxiv.org/abs/2106.03443, section 5.2: with
probability ``eps`` take an exploratory action, a fraction of which is the candidate action with
the largest per-action influence ``KL_k`` (:class:`~torchrl_oc.cai.scorer.CAIScorer` with
``write_candidates=True``); otherwise the policy action plus Gaussian noise.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.data import Composite, TensorSpec
from torchrl.envs.utils import ExplorationType, exploration_type

from torchrl_oc.cai.scorer import CAIScorer

__all__ = ["CausalActionExploration"]


class CausalActionExploration(TensorDictModuleBase):
    """Wrap a policy with CAI-guided exploration (CAI-act) and DDPG-style action noise.

    Causal action exploration of Seitzer, Schölkopf & Martius, "Causal Influence Detection for
    Improving Efficiency in Reinforcement Learning", NeurIPS 2021,
    https://arxiv.org/abs/2106.03443. The module runs ``policy`` and, under RANDOM exploration
    (``torchrl.envs.utils.exploration_type()`` is ``RANDOM`` or unset, as for torchrl's
    :class:`~torchrl.modules.AdditiveGaussianModule`), replaces the action of every batch
    element independently:

    - with probability ``eps`` it explores: with probability ``fraction_active`` the action is the
      CAI-argmax ``argmax_k KL_k`` over the K uniform candidate actions of ``scorer`` (the scorer
      is called on those rows only), otherwise a uniform action in the box;
    - otherwise it is the policy action plus ``N(0, (noise_std * (high - low) / 2)^2)`` noise,
      clipped to the box.

    Under DETERMINISTIC / MODE / MEAN / MEDIAN exploration the bare policy action is returned
    (not even clipped). With ``fraction_active=0`` and no scorer this is the plain DDPG+HER
    exploration (random-action probability ``eps`` and Gaussian noise) of the baselines.

    Any batch shape works (the action is ``[*B, act_dim]``; a collector over several envs is just
    a batch): the decision is made per row of the flattened ``[*B]`` batch, and the scorer's
    observation must have the same ``[*B]``. With a scorer over several entities (a dict of
    models), the candidate scores of all entities are summed before the argmax.

    Args:
        policy (TensorDictModuleBase, optional): the policy writing ``action_key``. ``None`` means
            the action is already in the tensordict (use the module after the policy, e.g. in a
            :class:`~tensordict.nn.TensorDictSequential`, like ``AdditiveGaussianModule``).
        action_spec (TensorSpec): the action box (``env.action_spec``: a ``Bounded`` spec, or a
            ``Composite`` holding it under ``action_key``).

    Keyword Args:
        scorer (CAIScorer, optional): built with ``write_candidates=True`` on the same action box.
            Required when ``fraction_active > 0``.
        eps (float): probability of an exploratory action. Defaults to 0.3 (paper).
        fraction_active (float): fraction of exploratory actions that are the CAI-argmax (the
            rest are uniform). Defaults to 1.0 (paper's headline).
        noise_std (float): std of the Gaussian noise as a fraction of the half box width.
            Defaults to 0.2 (paper; the Fetch box is [-1, 1]).
        action_key (NestedKey): defaults to ``"action"``.
        explored_key (NestedKey, optional): if given, a bool ``[*B]`` entry that is ``True`` for
            the rows with an exploratory action (uniform or CAI-argmax); all ``False`` outside
            RANDOM exploration. Defaults to ``None`` (not written).
        active_key (NestedKey, optional): if given, a bool ``[*B]`` entry that is ``True`` for
            the rows with a CAI-argmax action. Defaults to ``None`` (not written).
        generator (torch.Generator, optional): RNG of the exploration decisions, uniform actions
            and noise (the candidates use the scorer's own generator). Defaults to the global RNG.

    Returns:
        The input tensordict with ``action_key`` (and the optional flags) written.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl.data import Bounded
        >>> from torchrl.envs.utils import ExplorationType, set_exploration_type
        >>> from torchrl_oc.cai.scorer import CAIScorer
        >>> from torchrl_oc.modules.transition_model import GaussianTransitionModel
        >>> spec = Bounded(-1.0, 1.0, shape=(4,))
        >>> actor = TensorDictModule(
        ...     torch.nn.Sequential(torch.nn.Linear(25, 4), torch.nn.Tanh()),
        ...     in_keys=["observation"], out_keys=["action"],
        ... )
        >>> scorer = CAIScorer(GaussianTransitionModel(25, 4, 3, num_cells=16, depth=1), spec,
        ...                    num_samples=32, write_candidates=True, seed=0)
        >>> policy = CausalActionExploration(actor, spec, scorer=scorer, eps=0.3,
        ...                                  explored_key="explored",
        ...                                  generator=torch.Generator().manual_seed(0))
        >>> td = policy(TensorDict({"observation": torch.randn(2, 3, 25)}, [2, 3]))
        >>> td["action"].shape, td["explored"].shape
        (torch.Size([2, 3, 4]), torch.Size([2, 3]))
        >>> bool((td["action"].abs() <= 1).all())
        True
        >>> with set_exploration_type(ExplorationType.DETERMINISTIC):
        ...     td = policy(td)
        >>> torch.equal(td["action"], actor(td.clone())["action"])
        True
    """

    def __init__(
        self,
        policy: TensorDictModuleBase | None,
        action_spec: TensorSpec,
        *,
        scorer: CAIScorer | None = None,
        eps: float = 0.3,
        fraction_active: float = 1.0,
        noise_std: float = 0.2,
        action_key: NestedKey = "action",
        explored_key: NestedKey | None = None,
        active_key: NestedKey | None = None,
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__()
        for name, value in (("eps", eps), ("fraction_active", fraction_active)):
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, float))
                or not 0 <= value <= 1
            ):
                raise ValueError(f"{name} must be a probability in [0, 1], got {value!r}.")
        if isinstance(noise_std, bool) or not isinstance(noise_std, (int, float)) or noise_std < 0:
            raise ValueError(f"noise_std must be a number >= 0, got {noise_std!r}.")
        if isinstance(action_spec, Composite):
            if action_key not in action_spec.keys(True, True):
                raise ValueError(
                    f"The Composite action spec has no entry {action_key!r}; pass the action's "
                    "Bounded spec or set action_key."
                )
            action_spec = action_spec[action_key]
        low, high = CAIScorer._box(action_spec)
        if fraction_active > 0:
            if scorer is None:
                raise ValueError(
                    f"fraction_active={fraction_active} needs a scorer for the CAI-argmax actions: "
                    "pass scorer=CAIScorer(model, action_spec, num_samples=32, "
                    "write_candidates=True), or fraction_active=0 for uniform exploration only."
                )
            if not isinstance(scorer, CAIScorer) or not scorer.write_candidates:
                raise ValueError(
                    "The scorer must be a CAIScorer built with write_candidates=True (the "
                    "exploration needs the candidate actions and their per-action scores)."
                )
            if not (
                torch.allclose(scorer.action_low.cpu(), low)
                and torch.allclose((scorer.action_low + scorer.action_range).cpu(), high)
            ):
                raise ValueError(
                    "The scorer samples candidates from a different action box than action_spec: "
                    "build both from the same env.action_spec."
                )
        self.policy = policy
        self.scorer = scorer
        self.eps = float(eps)
        self.fraction_active = float(fraction_active)
        self.noise_std = float(noise_std)
        self.action_key = action_key
        self.explored_key = explored_key
        self.active_key = active_key
        self.generator = generator
        self.register_buffer("action_low", low)
        self.register_buffer("action_high", high)

        in_keys = list(policy.in_keys) if policy is not None else [action_key]
        if scorer is not None and scorer.observation_key not in in_keys:
            in_keys.append(scorer.observation_key)
        out_keys = list(policy.out_keys) if policy is not None else []
        if action_key not in out_keys:
            out_keys.append(action_key)
        out_keys += [k for k in (explored_key, active_key) if k is not None]
        self.in_keys = in_keys
        self.out_keys = out_keys

    def _rand(self, fn, shape, device):
        if self.generator is not None:
            return fn(shape, generator=self.generator, device=self.generator.device).to(device)
        return fn(shape, device=device)

    def _cai_argmax(self, obs: torch.Tensor) -> torch.Tensor:
        """The candidate action with the highest per-action influence, ``[n, act_dim]``."""
        res = self.scorer.score(obs)
        candidates = res[self.scorer.candidates_key]  # [n, K, A]
        key = self.scorer.candidate_scores_key
        # one entry per entity model (a single one for a single model): sum over entities
        scores = sum(res[self.scorer._key(key, key, name)] for name in self.scorer.models)
        best = scores.argmax(-1)  # [n]
        return candidates[torch.arange(candidates.shape[0], device=best.device), best]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Run the policy and apply the exploration (see the class docstring).

        Args:
            tensordict (TensorDictBase): input of the policy (and of the scorer), any batch shape.

        Returns:
            TensorDictBase: ``tensordict`` with the action (and optional flags) written.
        """
        if self.policy is not None:
            tensordict = self.policy(tensordict)
        action = tensordict.get(self.action_key)
        batch = action.shape[:-1]
        mode = exploration_type()
        if mode is not None and mode is not ExplorationType.RANDOM:
            for key in (self.explored_key, self.active_key):
                if key is not None:
                    tensordict.set(key, torch.zeros(batch, dtype=torch.bool, device=action.device))
            return tensordict

        dim = action.shape[-1]
        flat = action.reshape(-1, dim)
        n, device = flat.shape[0], flat.device
        low = self.action_low.to(device=device, dtype=flat.dtype)
        high = self.action_high.to(device=device, dtype=flat.dtype)
        # One draw of each kind per row, whatever the outcome: the RNG stream does not depend on
        # which rows explore.
        u_explore = self._rand(torch.rand, (n,), device)
        u_active = self._rand(torch.rand, (n,), device)
        uniform = low + (high - low) * self._rand(torch.rand, (n, dim), device).to(flat.dtype)
        noise = self._rand(torch.randn, (n, dim), device).to(flat.dtype)
        explore = u_explore < self.eps
        active = explore & (u_active < self.fraction_active)

        noisy = torch.clamp(flat + noise * (self.noise_std * (high - low) / 2), low, high)
        out = torch.where(explore.unsqueeze(-1), uniform, noisy)
        if self.fraction_active > 0 and bool(active.any()):
            obs = tensordict.get(self.scorer.observation_key)
            obs_flat = obs.reshape(-1, obs.shape[-1])
            if obs_flat.shape[0] != n:
                raise ValueError(
                    f"The scorer's observation {self.scorer.observation_key!r} has shape "
                    f"{tuple(obs.shape)}, the action {self.action_key!r} has shape "
                    f"{tuple(action.shape)}: they need the same batch dims [*B]."
                )
            best = self._cai_argmax(obs_flat[active.to(obs_flat.device)])
            out = out.index_put((active.nonzero().squeeze(-1),), best.to(out))
        tensordict.set(self.action_key, out.reshape(action.shape))
        if self.explored_key is not None:
            tensordict.set(self.explored_key, explore.reshape(batch))
        if self.active_key is not None:
            tensordict.set(self.active_key, active.reshape(batch))
        return tensordict

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(eps={self.eps}, fraction_active={self.fraction_active}, "
            f"noise_std={self.noise_std}, action_key={self.action_key!r}, "
            f"scorer={'None' if self.scorer is None else type(self.scorer).__name__}, "
            f"policy={self.policy})"
        )
