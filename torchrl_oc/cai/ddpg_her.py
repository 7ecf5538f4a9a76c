"""DDPG + HER with causal action influence: the config, the agent and the collector.

The pieces of ``examples/cai_ddpg_her.py`` (which keeps the training loop), for the RL
experiments of thesis ch. 5.4 / Seitzer, Schölkopf & Martius, "Causal Influence Detection for
Improving Efficiency in Reinforcement Learning", NeurIPS 2021, https://arxiv.org/abs/2106.03443:

====================  =================================================================
``variant``           what changes against DDPG + HER
====================  =================================================================
``her``               nothing (the baseline)
``per``               prioritized replay on TD errors (torchrl's ``PrioritizedSampler``)
``bonus``             reward ``+ 0.2 * clip(C(s'), 0, 2)``, total clipped to <= 0
``act``               exploratory actions are the CAI-argmax of 32 candidates
``prio``              episodes replayed with priority ``1 / rank`` of their total CAI
``all``               bonus + act + prio
``intrinsic``         reward ``clip(C(s'), 0, 10)`` only, no task reward
====================  =================================================================

- :class:`Config`: every option, with its help text (``--help`` prints it); :func:`parse_config`
  builds it from a command line, with ``--preset NAME`` (:data:`PRESETS`).
- :class:`Agent`: networks, losses, optimisers, replay buffer and the CAI parts of a config;
  :meth:`Agent.store` and :meth:`Agent.update` are the loop's two calls.
- :func:`make_collector`, :func:`make_diagnostics` (``cai_calls.csv`` rows) and
  :func:`stop_message` (what a run stopped by a non-finite value says).

Examples:
    >>> from torchrl_oc.envs import make_env
    >>> cfg = parse_config(["--variant", "all", "--cai-samples", "8", "--batch-size", "16"])
    >>> env = make_env(cfg.env)
    >>> agent = Agent(cfg, env)
    >>> agent.store(env.rollout(cfg.max_episode_steps, break_when_any_done=False).unsqueeze(0))
    >>> sorted(agent.update(2))
    ['loss_actor', 'loss_value', 'q']
    >>> env.close()
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import math
from pathlib import Path
from typing import Literal

import torch
from tensordict.nn import TensorDictModule
from torchrl.data import LazyTensorStorage, PrioritizedSampler, RandomSampler
from torchrl.modules import ValueOperator

from torchrl_oc import collectors
from torchrl_oc.cai.bonus import CAIRewardBonus
from torchrl_oc.cai.diagnostics import CAICallDiagnostics, load_or_make_held_out
from torchrl_oc.cai.exploration import CausalActionExploration
from torchrl_oc.cai.sampler import CAIPrioritizedSampler
from torchrl_oc.cai.schedule import RELEASE_MULTIPLIERS, CAISchedule
from torchrl_oc.cai.scorer import CAIScorer
from torchrl_oc.cai.trainer import CAITrainer, NonFiniteError
from torchrl_oc.collectors import resolve_collector
from torchrl_oc.data import GoalReachedReward, HERReplayBuffer
from torchrl_oc.envs import make_env
from torchrl_oc.modules import GaussianTransitionModel, GoalConditionedMLP, RunningNormalizer
from torchrl_oc.objectives import FlatSoftUpdate, GoalDDPGLoss, TransitionModelLoss
from torchrl_oc.utils.cli import load_presets, parse_dataclass
from torchrl_oc.utils.precision import resolve_precision
from torchrl_oc.utils.run_options import CollectorKind, LoggerKind, NumWorkers

__all__ = [
    "CAI_VARIANTS",
    "COLUMNS",
    "GOAL_ENVS",
    "PRESETS",
    "LEGACY_DEFAULTS",
    "RESUMABLE",
    "VARIANTS",
    "Agent",
    "Config",
    "NonFiniteError",
    "cai_precisions",
    "check_config",
    "check_goal_env",
    "env_factory",
    "make_collector",
    "make_diagnostics",
    "parse_config",
    "stop_message",
]

VARIANTS = ("her", "per", "bonus", "act", "prio", "all", "intrinsic")
CAI_VARIANTS = ("bonus", "act", "prio", "all", "intrinsic")
GOAL_ENVS = ("FetchPush", "FetchPickAndPlace", "FetchSlide", "FetchReach", "FetchRotTable")
COLUMNS = (
    "episodes",
    "env_steps",
    "success_rate",
    "mean_cai",
    "object_moved",
    "object_lifted",
    "wall_time_s",
)
# what runs saved before an option existed did (their config.json lacks it): a resumed run
# must keep doing that, whatever the option's default has become since
LEGACY_DEFAULTS = {
    "target_update": "episode",  # targets moved once per episode
    "cai_variance_head": "shared",
    "bonus_timing": "next",
    "normalizer_source": "collected",
    "init": "torchrl",
    "optimizers": "fused",
    "cai_rescore_latest_episodes": "0",  # the whole buffer after every training call
    "cai_full_rescore_every": "1",
}
# options that may differ between a run and its resumption
RESUMABLE = {
    "episodes",
    "resume",
    "checkpoint_every",
    "num_workers",
    "collector",
    "logger",
    "progress",
}


@dataclasses.dataclass
class Config:
    """DDPG + HER (+ CAI) settings; the defaults are the paper's (REFERENCE.md §1)."""

    variant: Literal["her", "per", "bonus", "act", "prio", "all", "intrinsic"] = "her"
    """what CAI adds to DDPG + HER (see the module docstring): her (nothing), per (TD-error
    prioritized replay), bonus, act (active exploration), prio (CAI-prioritized replay), all
    (bonus + act + prio), intrinsic (the CAI reward only)"""
    env: Literal["FetchPush", "FetchPickAndPlace", "FetchSlide", "FetchReach", "FetchRotTable"] = (
        "FetchPickAndPlace"
    )
    """a Fetch task or FetchRotTable"""
    episodes: int = 3000
    """training episodes, the 200 random warm-up episodes included"""
    seed: int = 0
    """seeds torch, the envs, the buffer and the exploration"""
    logdir: Path = Path("runs/cai_ddpg_her")
    """where config.json, progress.csv, progress.png and checkpoint/ go"""
    num_workers: NumWorkers = 1
    collector: CollectorKind = "auto"
    logger: LoggerKind = "csv"
    checkpoint_every: int = 100
    """episodes between checkpoints (0: never)"""
    resume: bool = False
    """continue from logdir/checkpoint"""
    eval_every: int = 100
    """training episodes between evaluations"""
    eval_episodes: int = 100
    """deterministic test episodes per evaluation"""
    warmup_episodes: int = 200
    """random-action episodes before the first update"""
    updates_per_episode: int = 20
    """DDPG updates per collected episode"""
    batch_size: int = 256
    """DDPG batch size"""
    buffer_episodes: int = 10000
    """replay capacity in episodes"""
    lr: float = 1e-3
    """actor and critic learning rate"""
    gamma: float = 0.98
    """discount"""
    polyak: float = 0.95
    """target <- polyak * target + (1 - polyak) * online, at each --target-update"""
    target_update: Literal["update", "episode"] = "update"
    """when the targets move: after every DDPG update (the authors' release) or once per episode"""
    init: Literal["torchrl", "xavier"] = "xavier"
    """actor and critic weights: torchrl's default init, or xavier-uniform weights with zero
    biases (the authors' release)"""
    optimizers: Literal["fused", "separate"] = "separate"
    """one fused Adam over actor and critic (their losses summed), or an Adam each with the
    critic stepped first and the actor loss computed after that step (the authors' release)"""
    normalizer_source: Literal["collected", "replay"] = "replay"
    """what the observation / goal normalisers learn from: collected = every stored episode
    (observations, desired and achieved goals); replay = every DDPG batch (observation and its
    relabelled goal, so priority-weighted under CAI-P; the authors' release)"""
    normalizer_warmup_batches: int = 200
    """with --normalizer-source replay: replay batches fed to the normalisers before the first
    DDPG update (the authors' release: 200)"""
    action_l2: float = 1.0
    """actor penalty on the squared action"""
    random_eps: float = -1.0
    """probability of an exploratory action; -1: 0.3 (0.2 for bonus)"""
    noise_std: float = 0.2
    """Gaussian action noise, in units of the action bound"""
    her_ratio: float = 0.8
    """share of relabelled samples (replay_k = 4)"""
    bonus_timing: Literal["next", "current"] = "current"
    """which state's CAI rewards transition t (bonus, all, intrinsic): next = C(s_{t+1}) (the
    paper), current = C(s_t) (the authors' release)"""
    cai_samples: int = 32
    """K, candidate actions of the CAI estimator"""
    cai_multiplier: float = 0.25
    """model steps per new transition after the first call. 0.25 (8x fewer steps than the
    release, about an hour per 3,000-episode run on one core): CAI-all with it reaches IQM 0.91
    over 8 seeds (benchmarks/results/cai_rl/FetchPickAndPlace/seeds.json,
    all-cheap-m0.25-first8-release-options); -1: the authors' released config of the variant
    (2, or 4 for intrinsic; RELEASE_MULTIPLIERS; --preset release), one seed at x2: 0.86"""
    cai_multiplier_initial: float = 8.0
    """model steps per transition at the first training call"""
    cai_train_every: int = 100
    """episodes between CAI model trainings (steps scale with it)"""
    cai_rescore_latest_episodes: int = 0
    """after a CAI model training call, rescore only the latest this many episodes, except on
    every --cai-full-rescore-every-th call (the first included); 0: the whole buffer after
    every call, as the authors' released configs do (their trainer has the option, unused). It
    cuts the rescoring cost; older episodes keep stale scores"""
    cai_full_rescore_every: int = 1
    """with --cai-rescore-latest-episodes: every this-many-th training call rescores the whole
    buffer"""
    cai_precision: Literal["auto", "bf16", "fp32"] = "auto"
    """CAI model training (and, unless --cai-score-precision says otherwise, scoring) precision:
    auto = bf16 autocast only where the host has native bf16 (AMX / AVX512-BF16), else fp32"""
    cai_score_precision: Literal["auto", "bf16", "fp32"] = "auto"
    """CAI scoring precision (buffer rescoring and exploration candidates); auto = the training
    precision where that is bf16, else bf16 only where the host has native bf16"""
    cai_diagnostics_episodes: int = 30
    """after every CAI model-training call, append detection AUC/AP, held-out NLL and the share
    of buffer episodes that moved the object to cai_calls.csv, on this many random and as many
    scripted labelled episodes (made once, cached in logdir/cai_held_out.pt); 0: no checks"""
    cai_variance_head: Literal["spectral", "shared"] = "spectral"
    """CAI model variance head: spectral (the authors' release) or shared"""
    max_episode_steps: int = 50
    """steps per episode (Fetch: 50)"""
    threads: int = 1
    """torch intra-op threads"""
    progress: bool = True
    """show tqdm bars"""


PRESETS = Path(__file__).resolve().parents[2] / "examples" / "presets" / "cai_ddpg_her"
"""The presets of ``examples/cai_ddpg_her.py``, one JSON file each (in a source checkout)."""


def parse_config(argv: list[str] | None = None, description: str | None = None) -> Config:
    """The :class:`Config` of a command line (tyro; ``--preset NAME`` from :data:`PRESETS`).

    Examples:
        >>> parse_config(["--variant", "all", "--seed", "3"]).cai_multiplier_initial
        8.0
        >>> parse_config(["--preset", "release"]).optimizers
        'separate'
    """
    return parse_dataclass(
        Config,
        argv,
        description=description or "DDPG + HER with causal action influence (CAI).",
        check=check_config,
        presets=load_presets(PRESETS),
    )


def check_config(cfg: Config, parser: argparse.ArgumentParser) -> None:
    """Errors tyro cannot see from the types (choices are ``Literal`` fields)."""
    if cfg.cai_diagnostics_episodes < 0:
        parser.error(f"--cai-diagnostics-episodes must be >= 0, got {cfg.cai_diagnostics_episodes}")
    if cfg.normalizer_warmup_batches < 0:
        parser.error(
            f"--normalizer-warmup-batches must be >= 0, got {cfg.normalizer_warmup_batches}"
        )
    if cfg.cai_rescore_latest_episodes < 0:
        parser.error(
            f"--cai-rescore-latest-episodes must be >= 0 (0: the whole buffer), got "
            f"{cfg.cai_rescore_latest_episodes}"
        )
    if cfg.cai_full_rescore_every < 1:
        parser.error(f"--cai-full-rescore-every must be >= 1, got {cfg.cai_full_rescore_every}")
    if cfg.cai_full_rescore_every > 1 and cfg.cai_rescore_latest_episodes == 0:
        parser.error(
            "--cai-full-rescore-every > 1 needs --cai-rescore-latest-episodes N: what the other "
            "calls rescore"
        )
    for name in ("episodes", "num_workers", "eval_episodes", "eval_every", "updates_per_episode"):
        if getattr(cfg, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(cfg, name)}")


def cai_precisions(cfg: Config) -> tuple[torch.dtype | None, torch.dtype | None]:
    """The autocast dtypes (None = fp32) of CAI model training and of CAI scoring."""
    train = resolve_precision(cfg.cai_precision, option="cai-precision")
    if cfg.cai_score_precision == "auto" and train is not None:
        return train, train
    return train, resolve_precision(cfg.cai_score_precision, option="cai-score-precision")


def env_factory(cfg: Config):
    """A picklable env constructor (multi-process collectors spawn their workers)."""
    return functools.partial(make_env, cfg.env)


def check_goal_env(env) -> None:
    keys = set(env.observation_spec.keys())
    missing = {"observation", "achieved_goal", "desired_goal"} - keys
    if missing:
        raise ValueError(
            f"--env {type(env).__name__} has no {sorted(missing)} in its observation spec: "
            "DDPG + HER needs a goal env with observation, achieved_goal and desired_goal."
        )


def _check_finite(value: torch.Tensor, what: str, where: str) -> None:
    if not bool(torch.isfinite(value).all()):
        raise NonFiniteError(
            f"the {what} is not finite ({float(value.detach().float().max())}) at {where}"
        )


class Agent:
    """Everything that learns, built from the config: networks, losses, buffer, CAI parts."""

    def __init__(self, cfg: Config, env) -> None:
        check_goal_env(env)
        obs_dim = env.observation_spec["observation"].shape[-1]
        goal_dim = env.observation_spec["desired_goal"].shape[-1]
        act_spec = env.action_spec
        act_dim = act_spec.shape[-1]
        self.obs_norm, self.goal_norm = RunningNormalizer(obs_dim), RunningNormalizer(goal_dim)
        actor_net = GoalConditionedMLP(self.obs_norm, self.goal_norm, act_dim, tanh_output=True)
        critic_net = GoalConditionedMLP(self.obs_norm, self.goal_norm, 1, action_dim=act_dim)
        if cfg.init == "xavier":  # before the loss copies the target networks
            for layer in [*actor_net.modules(), *critic_net.modules()]:
                if isinstance(layer, torch.nn.Linear):
                    torch.nn.init.xavier_uniform_(layer.weight)
                    torch.nn.init.zeros_(layer.bias)
        self.actor = TensorDictModule(
            actor_net, in_keys=["observation", "desired_goal"], out_keys=["action"]
        )
        critic = ValueOperator(critic_net, in_keys=["observation", "desired_goal", "action"])
        horizon = 1.0 / (1.0 - cfg.gamma)
        # returns of a {-1, 0} reward lie in [-horizon, 0]; of the intrinsic reward in [0, 10 h]
        clip = (0.0, 10.0 * horizon) if cfg.variant == "intrinsic" else (-horizon, 0.0)
        self.loss = GoalDDPGLoss(
            self.actor,
            critic,
            action_l2=cfg.action_l2,
            target_clip=clip,
            delay_actor=True,
            delay_value=True,
        )
        self.loss.make_value_estimator(gamma=cfg.gamma)
        self.target_updater = FlatSoftUpdate(self.loss, eps=cfg.polyak)
        self.target_every_update = cfg.target_update == "update"
        # fused kernels (the same Adam update as the per-tensor loop)
        if cfg.optimizers == "fused":
            self.optimizers = [torch.optim.Adam(self.loss.parameters(), lr=cfg.lr, fused=True)]
        else:  # critic first, then actor
            self.optimizers = [
                torch.optim.Adam(list(params.values(True, True)), lr=cfg.lr, fused=True)
                for params in (self.loss.value_network_params, self.loss.actor_network_params)
            ]
        self.normalize_from_replay = cfg.normalizer_source == "replay"
        self.normalizer_warmup_batches = cfg.normalizer_warmup_batches

        v = cfg.variant
        capacity = cfg.buffer_episodes * cfg.max_episode_steps
        if v == "per":
            sampler = PrioritizedSampler(capacity, alpha=0.6, beta=0.4)
        elif v in ("prio", "all"):
            sampler = CAIPrioritizedSampler(capacity)
        else:
            sampler = RandomSampler()
        score_key = ("next", "cai_score") if cfg.bonus_timing == "next" else "cai_score"
        if v in ("bonus", "all"):
            transform = CAIRewardBonus(0.2, c_max=2.0, score_key=score_key)
        elif v == "intrinsic":
            transform = CAIRewardBonus.intrinsic(score_key=score_key)
        else:
            transform = None
        self.rb = HERReplayBuffer(
            GoalReachedReward(0.05),
            her_ratio=cfg.her_ratio,
            storage=LazyTensorStorage(capacity),
            sampler=sampler,
            transform=transform,
            batch_size=cfg.batch_size,
            generator=torch.Generator().manual_seed(cfg.seed),
        )
        self.cai = None
        self.cai_model = None
        explorer_scorer = None
        # torch.Generator objects cannot be sent to spawned collector workers: with several
        # workers the policy draws from the global RNG (such runs are not bit-reproducible)
        seeded = resolve_collector(cfg.collector, cfg.num_workers) == "local"
        if v in CAI_VARIANTS:
            model = GaussianTransitionModel(
                obs_dim, act_dim, goal_dim, variance_head=cfg.cai_variance_head
            )
            self.cai_model = model
            bf16, score_dtype = cai_precisions(cfg)
            scorer = CAIScorer(
                model,
                act_spec,
                num_samples=cfg.cai_samples,
                autocast_dtype=score_dtype,
                seed=cfg.seed,
            )
            multiplier = cfg.cai_multiplier if cfg.cai_multiplier >= 0 else RELEASE_MULTIPLIERS[v]
            self.cai = CAITrainer(
                TransitionModelLoss(model, target_scale=50.0),
                scorer,
                self.rb,
                schedule=CAISchedule(
                    warmup_episodes=cfg.warmup_episodes,
                    train_every=cfg.cai_train_every,
                    episode_len=cfg.max_episode_steps,
                    multiplier=multiplier,
                    multiplier_initial=cfg.cai_multiplier_initial,
                ),
                autocast_dtype=bf16,
                update_priorities=v in ("prio", "all"),
                rescore_latest_episodes=cfg.cai_rescore_latest_episodes or None,
                full_rescore_every=cfg.cai_full_rescore_every,
                progress=cfg.progress,
                seed=cfg.seed,
            )
            if v in ("act", "all"):
                explorer_scorer = CAIScorer(
                    model,
                    act_spec,
                    num_samples=cfg.cai_samples,
                    write_candidates=True,
                    autocast_dtype=score_dtype,
                    seed=cfg.seed + 1 if seeded else None,
                )
        eps = cfg.random_eps if cfg.random_eps >= 0 else (0.2 if v == "bonus" else 0.3)
        self.policy = CausalActionExploration(
            self.actor,
            act_spec,
            scorer=explorer_scorer,
            eps=eps,
            fraction_active=1.0 if explorer_scorer is not None else 0.0,
            noise_std=cfg.noise_std,
            generator=torch.Generator().manual_seed(cfg.seed + 2) if seeded else None,
        )
        self.eval_scorer = None if self.cai is None else self.cai.scorer

    def store(self, batch) -> None:
        """Store a collected batch (scoring it for CAI); update the normalisers from it."""
        if not self.normalize_from_replay:
            self.obs_norm.update(batch["observation"])
            self.goal_norm.update(
                torch.cat([batch["desired_goal"], batch["next", "achieved_goal"]])
            )
        if self.cai is not None:
            self.cai.extend(batch)
        else:
            self.rb.extend(batch)

    def update(self, n: int, beta: float | None = None) -> dict[str, float]:
        """``n`` DDPG updates on HER batches, with soft target updates after each (or after all)."""
        if beta is not None:
            self.rb.sampler.beta = beta
        stats = torch.zeros(3)
        if self.normalize_from_replay and n and float(self.obs_norm.count) == 0:
            for _ in range(self.normalizer_warmup_batches):
                self._normalize_from(self.rb.sample())
        for i in range(n):
            sample = self.rb.sample()
            if self.normalize_from_replay:
                self._normalize_from(sample)
            out = self._step(sample, f"update {i + 1} of {n}")
            if isinstance(self.rb.sampler, PrioritizedSampler):
                _check_finite(out["td_error"], "TD priority", f"update {i + 1} of {n}")
                self.rb.update_priority(sample["index"], out["td_error"].sqrt())
            if self.target_every_update:
                self.target_updater.step()
            stats += torch.stack(
                [out["loss_actor"], out["loss_value"], out["pred_value"].mean()]
            ).detach()
        if not self.target_every_update and n:
            self.target_updater.step()
        stats /= max(n, 1)
        return dict(zip(("loss_actor", "loss_value", "q"), stats.tolist()))

    def _normalize_from(self, sample) -> None:
        self.obs_norm.update(sample["observation"])
        self.goal_norm.update(sample["desired_goal"])  # the relabelled goal

    def _step(self, sample, where: str) -> dict:
        """One actor and critic update: summed losses and one Adam, or critic then actor.

        Each loss is checked before its step (:class:`NonFiniteError`, the weights unchanged).
        """
        if len(self.optimizers) == 1:
            out = self.loss(sample)
            _check_finite(out["loss_value"], "DDPG critic loss", where)
            _check_finite(out["loss_actor"], "DDPG actor loss", where)
            self.optimizers[0].zero_grad(set_to_none=True)
            (out["loss_actor"] + out["loss_value"]).backward()
            self.optimizers[0].step()
            return out
        critic_opt, actor_opt = self.optimizers
        self.loss.sync_target_buffers()
        loss_value, out = self.loss.loss_value(sample)
        _check_finite(loss_value, "DDPG critic loss", where)
        critic_opt.zero_grad(set_to_none=True)
        loss_value.backward()
        critic_opt.step()
        loss_actor, _ = self.loss.loss_actor(sample)  # with the updated critic
        _check_finite(loss_actor, "DDPG actor loss", where)
        actor_opt.zero_grad(set_to_none=True)
        loss_actor.backward()
        actor_opt.step()
        return {**out, "loss_actor": loss_actor.detach(), "loss_value": loss_value.detach()}

    def state_dict(self) -> dict:
        state = {
            "loss": self.loss.state_dict(),
            "optimizer": [o.state_dict() for o in self.optimizers],
            "obs_norm": self.obs_norm.state_dict(),
            "goal_norm": self.goal_norm.state_dict(),
            "explore_rng": None
            if self.policy.generator is None
            else self.policy.generator.get_state(),
            "rb_rng": self.rb._rng.get_state(),
        }
        if self.cai is not None:
            state["cai"] = self.cai.state_dict()
            if self.policy.scorer is not None and self.policy.scorer.generator is not None:
                state["explore_scorer_rng"] = self.policy.scorer.generator.get_state()
            state["scorer_rng"] = self.cai.scorer.generator.get_state()
        return state

    def load_state_dict(self, state: dict) -> None:
        self.loss.load_state_dict(state["loss"])
        saved = state["optimizer"]
        saved = saved if isinstance(saved, list) else [saved]  # checkpoints before --optimizers
        if len(saved) != len(self.optimizers):
            raise ValueError(
                f"the checkpoint holds {len(saved)} optimisers, this --optimizers "
                f"{len(self.optimizers)}: resume with the run's own --optimizers."
            )
        for optimizer, opt_state in zip(self.optimizers, saved):
            optimizer.load_state_dict(opt_state)
        self.obs_norm.load_state_dict(state["obs_norm"])
        self.goal_norm.load_state_dict(state["goal_norm"])
        if state["explore_rng"] is not None and self.policy.generator is not None:
            self.policy.generator.set_state(state["explore_rng"])
        self.rb._rng.set_state(state["rb_rng"])
        if self.cai is not None:
            self.cai.load_state_dict(state["cai"])
            if "explore_scorer_rng" in state and self.policy.scorer.generator is not None:
                self.policy.scorer.generator.set_state(state["explore_scorer_rng"])
            self.cai.scorer.generator.set_state(state["scorer_rng"])


def make_collector(cfg: Config, agent: Agent, episodes_done: int):
    """The collector of the remaining training episodes (``--collector``, ``--num-workers``).

    Worker processes and Ray actors get the policy's weights after every batch; CAI-act's
    transition model is sent to them only when a model-training call has changed it.
    """
    steps = cfg.max_episode_steps
    remaining = cfg.episodes - episodes_done
    kwargs = dict(
        frames_per_batch=steps * cfg.num_workers,
        total_frames=math.ceil(remaining / cfg.num_workers) * steps * cfg.num_workers,
        init_random_frames=max(0, cfg.warmup_episodes - episodes_done) * steps,
        reset_at_each_iter=True,
        auto_register_policy_transforms=False,
    )
    scorer = agent.policy.scorer  # CAI-act's model: sent to ray workers when it was trained
    versioned = {scorer: lambda: agent.cai.train_calls} if scorer is not None else None
    return collectors.make_collector(
        cfg.collector, env_factory(cfg), agent.policy, num_workers=cfg.num_workers,
        versioned=versioned, **kwargs,
    )  # fmt: skip


def make_diagnostics(cfg: Config, agent: Agent, env) -> CAICallDiagnostics | None:
    """Held-out checks after each CAI model-training call (Fetch tasks with an object)."""
    if agent.cai is None or cfg.cai_diagnostics_episodes == 0 or cfg.env == "FetchReach":
        return None
    held_out = load_or_make_held_out(
        cfg.logdir / "cai_held_out.pt",
        cfg.env,
        episodes=cfg.cai_diagnostics_episodes,
        max_steps=cfg.max_episode_steps,
        progress=cfg.progress,
    )
    return CAICallDiagnostics(
        held_out,
        agent.cai_model,
        agent.cai.loss_module,
        env.action_spec,
        num_samples=cfg.cai_samples,
        autocast_dtype=agent.cai.scorer.autocast_dtype,
    )


def stop_message(cfg: Config, run: dict, err: Exception, last_checkpoint: int | None) -> str:
    """What a run stopped by a non-finite loss, priority or score tells its user."""
    where = (
        f"{cfg.logdir}: training stopped at episode {run['episodes']} (after "
        f"{run['updates']} DDPG updates): {err}."
    )
    if last_checkpoint is None:
        return f"{where} There is no checkpoint yet: start again with other settings."
    return (
        f"{where} The last good checkpoint is {cfg.logdir / 'checkpoint'} (episode "
        f"{last_checkpoint}): continue from it with --resume (it repeats the same steps, so "
        "change what diverged first: a resumed run keeps its options, a new --logdir does not)."
    )
