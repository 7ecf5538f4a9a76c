"""The learner of a SMORL run: networks, SAC loss, replay buffer and goal space, from a config."""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import LazyTensorStorage
from torchrl.modules import ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import SACLoss

from torchrl_oc.collectors import resolve_collector
from torchrl_oc.data import HERReplayBuffer
from torchrl_oc.modules import (
    GoalConditionedMLP,
    RunningNormalizer,
    SlotGoalCritic,
    make_slot_goal_sac_actor,
    normal_param_extractor,
)
from torchrl_oc.objectives import FlatSoftUpdate
from torchrl_oc.smorl.config import SMORLConfig, episode_steps
from torchrl_oc.smorl.goal_space import GoalSpaceDensity, UniformGoalBox
from torchrl_oc.smorl.matching_reward import MatchingReward
from torchrl_oc.smorl.relabel import SMORLRelabeler
from torchrl_oc.smorl.replay_buffer import SMORLReplayBuffer
from torchrl_oc.utils.precision import resolve_precision

__all__ = [
    "LOSS_STATS",
    "NOT_STORED",
    "FlatGaussianHead",
    "NonFiniteLossError",
    "SMORLAgent",
    "dense_goal_reward",
    "init_networks",
]

#: the SAC statistics of :meth:`SMORLAgent.update`: means over its updates
LOSS_STATS = ("loss_actor", "loss_q", "alpha", "entropy")

#: what the replay buffer does not keep: the images and the slot masks the slot encoder wrote
#: (visual SMORL learns from the slots' what / where / present; 10 masks of 64x64 floats per
#: transition would take 32 GB at the default buffer size)
NOT_STORED = (
    "pixels",
    "goal_pixels",
    ("slots", "mask"),
    ("next", "pixels"),
    ("next", "goal_pixels"),
    ("next", "slots", "mask"),
)


def dense_goal_reward(td):
    """``-sum_k ||achieved_k - goal_k||`` of relabelled flat samples (the env's ``"sum"`` reward)."""
    diff = td.get(("next", "achieved_goal")) - td.get("desired_goal")
    return -torch.linalg.vector_norm(diff.unflatten(-1, (-1, 2)), dim=-1).sum(-1, keepdim=True)


class FlatGaussianHead(nn.Module):
    """``GoalConditionedMLP`` -> ``(loc, scale)`` for a ``TanhNormal`` policy."""

    def __init__(self, mlp: GoalConditionedMLP, init_scale: float = 1.0) -> None:
        super().__init__()
        self.mlp, self.extract = mlp, normal_param_extractor(init_scale)

    def forward(self, observation, goal):
        return self.extract(self.mlp(observation, goal))


class NonFiniteLossError(RuntimeError):
    """A SAC loss that is NaN or infinite: the run stops instead of training on."""


class SMORLAgent:
    """Everything that learns in a SMORL run, built from its config.

    Reference: SMORL (Zadaianchuk, Seitzer & Martius, ICLR 2021,
    https://arxiv.org/abs/2011.14381). ``--policy attention``: the goal-attention actor and twin
    critics over slots (:func:`~torchrl_oc.modules.make_slot_goal_sac_actor`,
    :class:`~torchrl_oc.modules.SlotGoalCritic`), the goal space fitted to the pre-training
    slots, the relabelling replay buffer (:class:`~torchrl_oc.smorl.SMORLReplayBuffer`);
    ``--policy flat``: MLPs on the state vector and the full goal with HER. Both train with
    torchrl's ``SACLoss`` (twin critics, automatic entropy) and a soft target update after
    every step, under the autocast of ``--precision``.

    Args:
        cfg (SMORLConfig): the run's settings.
        pretrain (dict): :func:`~torchrl_oc.smorl.builders.pretrain_data` of ``cfg``.

    Examples:
        >>> from torchrl_oc.smorl.builders import pretrain_data
        >>> from torchrl_oc.smorl.config import parse_config
        >>> cfg = parse_config(["--n-objects", "1", "--pretrain-steps", "20", "--batch-size", "4"])
        >>> agent = SMORLAgent(cfg, pretrain_data(cfg))
        >>> agent.autocast_dtype in (None, torch.bfloat16), type(agent.density).__name__
        (True, 'GoalSpaceDensity')
    """

    def __init__(self, cfg: SMORLConfig, pretrain: dict) -> None:
        self.cfg = cfg
        self.reward = MatchingReward(
            alpha=cfg.alpha, r_no_goal=cfg.r_no_goal, solved_threshold=cfg.solved_threshold
        )
        capacity = cfg.buffer_size
        rb_generator = torch.Generator().manual_seed(cfg.seed)
        action_spec = pretrain["action_spec"]
        act_dim = action_spec.shape[-1]
        if cfg.policy == "attention":
            slots = pretrain["slots"]
            where_dim = slots["where"].shape[-1]  # xy (ground truth), + spread (learned slots)
            what_alpha = cfg.alpha if cfg.goal_density == "per_object" else None
            density = GoalSpaceDensity(where_dim, what_alpha=what_alpha)
            if cfg.goal_density == "uniform":
                density = UniformGoalBox(*pretrain["object_area"])
            self.density = density.fit(
                slots["where"],
                slots["present"],
                what=slots["what"],
                generator=torch.Generator().manual_seed(cfg.seed),
            )
            what_dim = slots["what"].shape[-1]
            mean, std = self.density.mean_std()
            kwargs = dict(
                num_heads=cfg.num_heads,
                head_dim=cfg.head_dim,
                num_learned_queries=cfg.learned_queries,
                num_slots=slots.shape[-1] if cfg.aggregation == "concat" else None,
                num_cells=cfg.num_cells,
                in_loc=torch.cat([torch.zeros(what_dim), mean]),
                in_scale=torch.cat([torch.ones(what_dim), std]),
            )
            slot_dim = what_dim + where_dim
            self.actor = make_slot_goal_sac_actor(
                slot_dim, action_spec, depth=cfg.policy_depth, init_scale=cfg.init_scale, **kwargs
            )
            qvalue = SlotGoalCritic(slot_dim, act_dim, depth=cfg.q_depth, **kwargs)
            relabeler = SMORLRelabeler(
                self.reward,
                self.density,
                proportions=(cfg.relabel_original, cfg.relabel_imagined, cfg.relabel_future),
                max_episode_steps=episode_steps(cfg),
            )
            self.rb = SMORLReplayBuffer(
                relabeler,
                storage=LazyTensorStorage(capacity),
                batch_size=cfg.batch_size,
                generator=rb_generator,
            )
        else:
            self.density = None
            data = pretrain["data"]
            obs_norm = RunningNormalizer(data["observation"].shape[-1])
            goal_norm = RunningNormalizer(data["desired_goal"].shape[-1])
            obs_norm.update(data["observation"])  # fitted once, then fixed
            goal_norm.update(torch.cat([data["desired_goal"], data["next", "achieved_goal"]]))
            mlp = dict(num_cells=cfg.flat_num_cells, depth=cfg.flat_depth)
            q_mlp = dict(num_cells=cfg.flat_q_num_cells or cfg.flat_num_cells, depth=cfg.flat_depth)
            head = FlatGaussianHead(
                GoalConditionedMLP(obs_norm, goal_norm, 2 * act_dim, **mlp), cfg.init_scale
            )
            self.actor = ProbabilisticActor(
                TensorDictModule(
                    head, in_keys=["observation", "desired_goal"], out_keys=["loc", "scale"]
                ),
                in_keys=["loc", "scale"],
                spec=action_spec,
                distribution_class=TanhNormal,
                distribution_kwargs={
                    "low": action_spec.space.low,
                    "high": action_spec.space.high,
                },
                return_log_prob=True,
            )
            qvalue = ValueOperator(
                GoalConditionedMLP(obs_norm, goal_norm, 1, action_dim=act_dim, **q_mlp),
                in_keys=["observation", "desired_goal", "action"],
            )
            self.rb = HERReplayBuffer(
                dense_goal_reward,
                her_ratio=cfg.her_ratio,
                goal_pool=pretrain.get("goal_pool"),
                goal_pool_ratio=cfg.flat_env_goal_ratio,
                storage=LazyTensorStorage(capacity),
                batch_size=cfg.batch_size,
                generator=rb_generator,
            )
        self.loss = SACLoss(
            self.actor,
            qvalue,
            num_qvalue_nets=2,
            loss_function="l2",
            delay_qvalue=True,
            target_entropy="auto",
            action_spec=action_spec,
        )
        self.loss.make_value_estimator(gamma=cfg.gamma)
        self.target_updater = FlatSoftUpdate(self.loss, tau=cfg.tau)
        self.optimizer = torch.optim.Adam(self.loss.parameters(), lr=cfg.lr, fused=True)
        #: the SAC loss forward's autocast dtype (``None``: fp32), from ``--precision``
        self.autocast_dtype = resolve_precision(cfg.precision, option="precision")
        self._loss_terms = self.loss_terms
        if cfg.compile:
            # inductor draws its own random numbers unless told otherwise; this keeps eager's
            # RNG stream (the actor's samples), so seeds and --resume mean the same as eager
            torch._inductor.config.fallback_random = True
            self._loss_terms = torch.compile(self.loss_terms)
        # goals of the training envs: seeded in the main process (workers use their global RNG)
        local = resolve_collector(cfg.collector, cfg.num_workers) == "local"
        self.goal_generator = torch.Generator() if local else None

    def update(self, n: int) -> dict[str, float]:
        """``n`` SAC updates on relabelled batches, each followed by a soft target update."""
        stats = torch.zeros(4)
        for i in range(n):
            loss, terms = self._loss_terms(self.rb.sample())
            if not bool(torch.isfinite(loss)):  # before the step: the networks stay as they were
                raise NonFiniteLossError(
                    f"non-finite SAC loss in update {i + 1} of {n} ("
                    + ", ".join(f"{k}={v:.4g}" for k, v in zip(LOSS_STATS, terms.tolist()))
                    + ")"
                )
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.optimizer.step()
            self.target_updater.step()
            stats += terms
        stats /= max(n, 1)
        return dict(zip(LOSS_STATS, stats.tolist()))

    def loss_terms(self, batch) -> tuple[torch.Tensor, torch.Tensor]:
        """The summed SAC loss of a batch and its detached ``LOSS_STATS`` (compiled under
        ``--compile``)."""
        dtype = self.autocast_dtype
        with torch.autocast("cpu", dtype=dtype or torch.bfloat16, enabled=dtype is not None):
            out = self.loss(batch)
        loss = (out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]).float()
        terms = [out["loss_actor"], out["loss_qvalue"], out["alpha"], out["entropy"]]
        return loss, torch.stack([t.float() for t in terms]).detach()

    def state_dict(self) -> dict:
        """The loss (networks, targets, entropy coefficient), optimiser, buffer RNG, density."""
        return {
            "loss": self.loss.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "rb_rng": self.rb._rng.get_state(),
            "density": None if self.density is None else self.density.state_dict(),
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict` (the replay buffer itself is loaded separately)."""
        self.loss.load_state_dict(state["loss"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.rb._rng.set_state(state["rb_rng"])
        if self.density is not None:
            self.density.load_state_dict(state["density"])


def init_networks(agent: SMORLAgent, run_dir: str | Path) -> int:
    """Load the networks of another run's last checkpoint into ``agent`` (``--init-from``);
    returns the env steps that run had trained."""
    path = Path(run_dir) / "checkpoint" / "state.pt"
    if not path.is_file():
        raise ValueError(
            f"--init-from {run_dir}: there is no checkpoint/state.pt there; give the --logdir of "
            "an earlier examples/smorl.py run"
        )
    state = torch.load(path, weights_only=False)
    ours, theirs = agent.loss.state_dict(), state["agent"]["loss"]
    misfit = sorted(set(ours) ^ set(theirs)) or [
        k for k in ours if ours[k].shape != theirs[k].shape
    ]
    if misfit:
        raise ValueError(
            f"--init-from {run_dir}: its networks do not fit this run's ({misfit[0]} and "
            f"{len(misfit) - 1} more differ); use the same --representation, --policy, --encoder "
            "and network sizes"
        )
    agent.loss.load_state_dict(theirs)
    return int(state["run"]["env_steps"])
