"""SMORL: SAC with goal-conditioned attention over slots, on multi-object rearrangement.

Reproduces thesis ch. 4 / Zadaianchuk, Seitzer & Martius, "Self-supervised Visual Reinforcement
Learning with Object-centric Representations", ICLR 2021, https://arxiv.org/abs/2011.14381, on
``MultiObjectRearrange`` with torchrl's ``SACLoss``, ``SoftUpdate``, ``ProbabilisticActor`` /
``TanhNormal`` and collectors, and the pieces of ``torchrl_oc.smorl``:

================  ====================================================================
``--policy``      what is trained
================  ====================================================================
``attention``     SMORL: goal-attention actor / twin critics over slots; each training
                  episode (H steps) pursues one imagined goal slot, rewarded by eq. (7);
                  replay relabelled 10 / 50 / 40 % original / imagined / future-matched
``flat``          the SAC + HER baseline: MLPs on the concatenated state vector and the
                  full goal, 50-step episodes, HER (future, 80 %), reward ``-sum_k d_k``
================  ====================================================================

``--aggregation concat`` keeps everything of ``attention`` but the attention: its networks read
the slots concatenated in order (``ConcatenatedSlots``), the ablation that asks whether the
attention or the SMORL goals and data decide a result.

``--representation gt`` gives the slots from the simulator (``GroundTruthSlots``);
``--representation slots --encoder PATH`` encodes the rendered images with a pre-trained slot
model (``SlotEncoderTransform.from_checkpoint``).

The loop, per iteration: collect one episode per env, store it, take ``--utd`` SAC updates per
collected env step (after ``--warmup-steps`` steps of uniform actions, or of the untrained policy
with ``--warmup-policy policy``), each followed by a soft target
update; every ``--eval-every`` env steps evaluate: ``attention`` by composition
(``SubgoalComposer``: the goal's sub-goals one at a time, H steps each, skipping solved ones),
``flat`` with the full goal, both for ``(2 (N + 1) - 1) H`` steps; write ``progress.csv``
(average final object distance, the passive policy's, success) and ``progress.png``.

Usage::

    python examples/smorl.py --n-objects 3 --steps 60000 --logdir runs/smorl/gt_attention_3obj/seed0
    python examples/smorl.py ... --resume      # continue a killed run from its last checkpoint
    python examples/smorl.py --n-objects 2 ... --init-from RUN_DIR  # start from another run's networks
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import time
from pathlib import Path
from typing import Literal

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.data import LazyTensorStorage
from torchrl.envs import ExplorationType, FlattenObservation, TransformedEnv, set_exploration_type
from torchrl.modules import ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import SACLoss
from tqdm.auto import tqdm

from torchrl_oc.data import HERReplayBuffer
from torchrl_oc.envs import make_env
from torchrl_oc.envs._rearrange_scene import TABLE_CENTER
from torchrl_oc.modules import (
    GoalConditionedMLP,
    RunningNormalizer,
    SlotGoalCritic,
    make_slot_goal_sac_actor,
    normal_param_extractor,
)
from torchrl_oc.objectives import FlatSoftUpdate
from torchrl_oc.smorl import (
    SLOT_PRESENCE,
    GoalSpaceDensity,
    MatchingReward,
    SMORLRelabeler,
    SMORLReplayBuffer,
    SubgoalComposer,
    UniformGoalBox,
    arm_subgoal,
    make_slot_transform,
    make_smorl_env,
)
from torchrl_oc.smorl.plot import plot_distance_runs
from torchrl_oc.utils import ProgressLog
from torchrl_oc.utils.cli import load_presets
from torchrl_oc.utils.precision import resolve_precision
from torchrl_oc.utils.run_dir import (
    load_checkpoint,
    parse_dataclass,
    prepare_logdir,
    save_checkpoint,
)

REPRESENTATIONS = ("gt", "slots")
POLICIES = ("attention", "flat")
MODES = ("rearrange", "push")
WARMUP_POLICIES = ("policy", "random")
AGGREGATIONS = ("attention", "concat")
HAND_STARTS = ("fixed", "random")
GOAL_DENSITIES = ("pooled", "per_object", "uniform")
#: --workspace: MultiObjectRearrange's hand_range / rim_range (None: the env's defaults)
WORKSPACES = {
    "table": {"hand_range": None, "rim_range": None},
    "reachable": {"hand_range": (0.25, 0.35), "rim_range": (0.20, 0.30)},
    "inset": {"hand_range": None, "rim_range": (0.20, 0.30)},
    # the SMORL release's Sawyer geometry turned onto the Fetch table (its y is our x): goals
    # and starts in a 0.25 x 0.40 m box, rims (its object bounds) 3-4 cm beyond it, the
    # gripper's box (its mocap bounds) over the rims
    "authors": {
        "hand_range": (0.20, 0.245),
        "rim_range": (0.19, 0.24),
        "object_range": (0.125, 0.20),
    },
}
COLUMNS = (
    "env_steps",
    "avg_final_distance",
    "passive_distance",
    "success_rate",
    "updates",
    "wall_time_s",
    "episodes",
    "env_steps_per_s",
    "updates_per_s",
    "eval_s",
    "loss_q",
    "loss_actor",
    "alpha",
    "entropy",
)
#: the SAC statistics logged with each evaluation: means over the updates of the last iteration
LOSS_STATS = ("loss_actor", "loss_q", "alpha", "entropy")
# options that may differ between a run and its resumption
RESUMABLE = {
    "steps",
    "resume",
    "checkpoint_every",
    "num_workers",
    "progress",
    "compile",
    "precision",
}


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


@dataclasses.dataclass
class Config:
    """SMORL / flat SAC settings; the defaults are sized for 2 CPU cores (REFERENCE.md §2)."""

    representation: str = "gt"
    """gt (simulator state) or slots (pre-trained slot encoder, --encoder)"""
    encoder: str = ""
    """slot model checkpoint for --representation slots"""
    slot_presence: str = "objects"
    """which learned slots are present (goals, sub-goals, attention): objects (the largest mask
    somewhere, not spread like the background) or area (every slot covering 0.2 % of the image,
    the background's and empty slots included; the visual runs before 2026-12-20)"""
    slot_permanence: int = 0
    """learned slots: hold a slot that vanished (a puck under the gripper) for up to this many
    steps (torchrl_oc.transforms.SlotPermanence, matched by what within --alpha); 0: off. Seen
    from the top the gripper hides the puck it pushes, and eq. 7 then gives r_no_goal on nearly
    every pushing step (benchmarks/results/slot_matching.json)"""
    policy: str = "attention"
    """attention (SMORL) or flat (SAC + HER on the state vector)"""
    n_objects: int = 3
    """pucks in training, 1 to 4"""
    eval_n_objects: int = 0
    """pucks in evaluation (0: as in training); attention policies only"""
    mode: str = "rearrange"
    """rearrange (random starts) or push (fixed starts)"""
    steps: int = 60000
    """training env steps, warm-up included"""
    seed: int = 0
    """seeds torch, the envs, the buffer and the goals"""
    logdir: Path = Path("runs/smorl")
    """where config.json, progress.csv, progress.png and checkpoint/ go"""
    num_workers: int = 1
    """envs, each in its own process when > 1 (MultiSyncCollector)"""
    checkpoint_every: int = 10000
    """env steps between checkpoints (0: only at the end)"""
    resume: bool = False
    """continue from logdir/checkpoint"""
    init_from: str = ""
    """the run directory (--logdir) of an earlier run of this script whose last networks (actor,
    twin critics and their targets, entropy coefficient) start this run, e.g. a curriculum over
    numbers of objects (the attention networks read any number of slots); the replay buffer,
    optimiser, goal density and counters start fresh. The networks must have the same shapes"""
    eval_every: int = 5000
    """env steps between evaluations"""
    eval_episodes: int = 10
    """test episodes per evaluation"""
    eval_protocol: Literal["ours", "authors"] = "ours"
    """evaluation by composition (SubgoalComposer's protocol): ours (the goal's sub-goals,
    an attempt ends once its sub-goal is solved, the episode once all are) or authors (the
    authors' code: the pucks and, with ground-truth slots, the hand's start pose; every attempt
    H steps; cyclic with skips of solved sub-goals until they come back round)"""
    eval_stop_when_solved: bool = True
    """--eval-protocol ours: end an evaluation attempt once its sub-goal is solved;
    --no-eval-stop-when-solved gives every attempt its H steps, as the authors' code does"""
    warmup_steps: int = 2000
    """env steps before the first update"""
    warmup_policy: str = "random"
    """who acts in the warm-up: random (uniform actions) or policy (the untrained policy, as the
    SMORL release; here it moves a puck in fewer episodes, benchmarks/smorl_exploration.py)"""
    pretrain_steps: int = 2000
    """random-action env steps whose slots fit the goal density and the input normalisation"""
    utd: float = 0.5
    """SAC updates per collected env step (the reference: 1)"""
    batch_size: int = 256
    """SAC batch size (the reference: 2048)"""
    buffer_size: int = 200000
    """replay capacity in transitions"""
    lr: float = 1e-3
    """actor, critic and entropy learning rate"""
    init_scale: float = 1.0
    """the policy's initial TanhNormal scale (the SMORL release: 0.2; here an untrained policy at
    0.2 drives the arm to the table's edge and moves a puck in few episodes,
    benchmarks/smorl_exploration.py)"""
    hand_start: str = "fixed"
    """where the gripper starts a training episode: fixed (the env's start pose) or random
    (uniform in the gripper's box, meant to teach the policy to act from where an earlier
    sub-goal left the arm; on 1 object at 40k env steps its later composition attempts still
    failed, benchmarks/results/smorl/README.md); evaluation starts fixed"""
    chain_subgoals: int = 1
    """training episodes (sub-goals) per physical reset (MultiObjectRearrange's chain_episodes):
    above 1 a new sub-goal goes on from where the last one left the arm and the pucks, as the
    later attempts of evaluation by composition do; 0: 2N - 1, one composition's worth. On 2
    objects at 70k env steps it did worse than fixed resets (final distance 1.05 of passive
    against 0.78; 89 % of evaluation attempts stalled against 67 %,
    benchmarks/results/smorl/README.md)"""
    workspace: str = "table"
    """table: the env's default geometry (the pucks' rims at the table edges, the gripper's box
    5 cm inside them, so a puck at a rim cannot be pushed back); reachable: rims 5 cm inside
    the edges and the gripper's box 5 cm outside the rims, so the gripper can get behind any
    puck, as in the SMORL release's env, which keeps its pucks inside the hand's box; inset: the
    rims 5 cm inside the edges and the default gripper's box, whose edges then lie on the rims,
    so the gripper still gets behind a puck at a rim but has no room beyond the pucks; authors:
    the SMORL release's geometry (its 0.40 x 0.25 m goal box as the object area, rims 3-4 cm
    beyond it, the gripper's box over them)"""
    rim_clamp: bool = True
    """set a puck the gripper squeezes into a rim back against it (MultiObjectRearrange's
    rim_clamp; without it such pucks went through the rims, most often with --workspace
    reachable or inset; --no-rim-clamp gives the runs before 2026-12-21)"""
    n_substeps: int = 20
    """MuJoCo substeps of 2 ms per env step (MultiObjectRearrange's n_substeps): 20 is Fetch's
    0.04 s, 50 the SMORL release's 0.1 s (with --action-scale 0.1 the hand then moves at most
    1 m/s instead of 2.5)"""
    action_scale: float = 0.1
    """metres of gripper motion per unit action (MultiObjectRearrange's own default is Fetch's
    0.05; the SMORL release's Sawyer moves 0.1; at 0.05 random actions move a puck in half as
    many episodes, benchmarks/smorl_exploration.py)"""
    gamma: float = 0.95
    """discount"""
    tau: float = 0.05
    """target <- (1 - tau) target + tau online, after every update"""
    horizon: int = 0
    """H, steps per sub-goal (training episode, evaluation attempt); 0: 20 rearrange, 15 push"""
    flat_episode_steps: int = 50
    """training episode length of the flat baseline"""
    num_heads: int = 3
    """attention heads"""
    head_dim: int = 16
    """key / query size per head (the reference: 8 for 2 objects, 16 for 3-4)"""
    learned_queries: int = 0
    """input-independent attention queries"""
    aggregation: str = "attention"
    """how the attention policy's networks read the slots: attention (SMORL) or concat (the
    ablation: MLPs on the slots concatenated in order, same goals and data; a fixed number of
    slots)"""
    num_cells: int = 128
    """MLP width of the attention networks"""
    policy_depth: int = 2
    """policy MLP hidden layers"""
    q_depth: int = 3
    """critic MLP hidden layers"""
    flat_num_cells: int = 256
    """MLP width of the flat networks (3 hidden layers)"""
    goal_density: str = "pooled"
    """where imagined goals (goal sampler and relabelling) take their positions from: pooled (one
    density over every present slot, the paper's wording), per_object (the positions of the
    slots matching the goal's what within --alpha; learned slots' arm and pucks occupy
    different where regions, benchmarks/results/smorl/README.md) or uniform (uniform over the
    env's object area, where pucks start and evaluation goals lie, as the authors' code;
    ground-truth slots)"""
    goal_separation: float = 0.0
    """metres between an imagined training goal and the other present slots at reset (the
    authors' env keeps goals 2.5 puck radii, 0.125 m, apart); 0: off"""
    relabel_original: float = 0.1
    """share of replay samples keeping their goal"""
    relabel_imagined: float = 0.5
    """share given an imagined goal (same object, sampled position)"""
    relabel_future: float = 0.4
    """share given the goal object's future position (matched steps only)"""
    her_ratio: float = 0.8
    """flat: share of HER-relabelled samples (future strategy)"""
    alpha: float = 1.2
    """what-distance threshold of a match (eq. 7)"""
    r_no_goal: float = -1.5
    """reward when the goal object is not matched"""
    solved_threshold: float = 0.05
    """a sub-goal is solved within this distance (metres)"""
    threads: int = 1
    """torch intra-op threads"""
    compile: bool = False
    """torch.compile the SAC loss forward (about 2 minutes to compile; see
    benchmarks/results/smorl_update_speed_compile.json for its speed and numerics)"""
    precision: Literal["auto", "bf16", "fp32"] = "auto"
    """the SAC loss forward's precision: auto (bf16 autocast where the CPU has native bf16,
    torchrl_oc.utils.precision, else fp32), bf16 (even where it is emulated, with a warning) or
    fp32. On 1 object the critic of a bf16 run diverged (loss 8e24 by 20k env steps) where the
    same fp32 run learned to push (benchmarks/results/smorl/README.md); a non-finite SAC loss
    stops the run with an error naming the last good checkpoint"""
    progress: bool = True
    """show a tqdm bar"""


def check_config(cfg: Config, parser) -> None:
    for name, valid in (
        ("representation", REPRESENTATIONS),
        ("policy", POLICIES),
        ("mode", MODES),
        ("warmup_policy", WARMUP_POLICIES),
        ("aggregation", AGGREGATIONS),
        ("hand_start", HAND_STARTS),
        ("workspace", tuple(WORKSPACES)),
        ("slot_presence", tuple(SLOT_PRESENCE)),
        ("goal_density", GOAL_DENSITIES),
    ):
        if getattr(cfg, name) not in valid:
            parser.error(
                f"unknown --{name} {getattr(cfg, name)!r}; choose one of {', '.join(valid)}"
            )
    if not 1 <= cfg.n_objects <= 4:
        parser.error(f"--n-objects must be in 1..4, got {cfg.n_objects}")
    if not 0 <= cfg.eval_n_objects <= 4:
        parser.error(
            f"--eval-n-objects must be in 1..4 (0: as --n-objects), got {cfg.eval_n_objects}"
        )
    if cfg.policy == "flat" and cfg.eval_n_objects not in (0, cfg.n_objects):
        parser.error(
            "--eval-n-objects differs from --n-objects, but a flat policy reads a state vector "
            "of fixed size: only --policy attention works with another number of objects"
        )
    if cfg.aggregation == "concat" and cfg.policy != "attention":
        parser.error("--aggregation concat is an ablation of the attention policy's networks")
    if cfg.aggregation == "concat" and cfg.eval_n_objects not in (0, cfg.n_objects):
        parser.error(
            "--aggregation concat reads a fixed number of slots: evaluate it on --n-objects "
            "(or use --aggregation attention)"
        )
    if cfg.policy == "flat" and cfg.representation != "gt":
        parser.error("--policy flat reads the simulator state: use it with --representation gt")
    if cfg.representation == "slots" and not cfg.encoder:
        parser.error("--representation slots needs --encoder PATH (a pre-trained slot model)")
    if cfg.goal_density == "uniform" and cfg.representation != "gt":
        parser.error(
            "--goal-density uniform samples xy in the env's object area: use it with "
            "--representation gt (learned slots' where is in image coordinates)"
        )
    if not cfg.goal_separation >= 0:
        parser.error(f"--goal-separation must be >= 0 (metres), got {cfg.goal_separation}")
    if cfg.slot_permanence and cfg.representation != "slots":
        parser.error("--slot-permanence holds learned slots: use it with --representation slots")
    for name in (
        "steps",
        "n_substeps",
        "num_workers",
        "eval_every",
        "eval_episodes",
        "batch_size",
        "buffer_size",
    ):
        if getattr(cfg, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(cfg, name)}")
    for name in (
        "warmup_steps",
        "pretrain_steps",
        "checkpoint_every",
        "horizon",
        "learned_queries",
        "chain_subgoals",
        "slot_permanence",
    ):
        if getattr(cfg, name) < 0:
            parser.error(f"--{name.replace('_', '-')} must be >= 0, got {getattr(cfg, name)}")
    if cfg.pretrain_steps < 2:
        parser.error("--pretrain-steps must be >= 2 (the goal density needs data)")
    for name in ("utd", "init_scale", "action_scale"):
        if not getattr(cfg, name) > 0:
            parser.error(f"--{name.replace('_', '-')} must be > 0, got {getattr(cfg, name)}")
    shares = (cfg.relabel_original, cfg.relabel_imagined, cfg.relabel_future)
    if min(shares) < 0 or abs(sum(shares) - 1) > 1e-6:
        parser.error(
            f"--relabel-original/-imagined/-future must be >= 0 and sum to 1, got {shares}"
        )


#: the presets (``--preset NAME``): one JSON file per headline run, named as its results folder
PRESETS = Path(__file__).resolve().parent / "presets" / "smorl"


def parse_config(argv: list[str] | None = None) -> Config:
    return parse_dataclass(
        Config,
        argv,
        description=__doc__.splitlines()[0],
        check=check_config,
        presets=load_presets(PRESETS),
    )


def horizon(cfg: Config) -> int:
    return cfg.horizon or (20 if cfg.mode == "rearrange" else 15)


def chain_subgoals(cfg: Config) -> int:
    """Training episodes per physical reset (``--chain-subgoals``; 0: one composition's worth)."""
    return cfg.chain_subgoals or 2 * cfg.n_objects - 1


def env_options(cfg: Config) -> dict:
    """The ``MultiObjectRearrange`` options of training and evaluation envs alike."""
    return {
        "action_scale": cfg.action_scale,
        "rim_clamp": cfg.rim_clamp,
        "n_substeps": cfg.n_substeps,
        **WORKSPACES[cfg.workspace],
    }


def episode_steps(cfg: Config) -> int:
    """Training episode length: one sub-goal (attention) or ``--flat-episode-steps``."""
    return horizon(cfg) if cfg.policy == "attention" else cfg.flat_episode_steps


def eval_steps(cfg: Config, n_objects: int) -> int:
    return (2 * (n_objects + 1) - 1) * horizon(cfg)


def make_flat_env(
    cfg: Config,
    n_objects: int,
    max_episode_steps: int,
    hand_start: str = "fixed",
    chain_episodes: int = 1,
):
    """MultiObjectRearrange with the per-object goals flattened to vectors (flat SAC + HER)."""
    base = make_env(
        "MultiObjectRearrange",
        n_objects=n_objects,
        mode=cfg.mode,
        action_mode="xy",
        **env_options(cfg),
        max_episode_steps=max_episode_steps,
        hand_start=hand_start,
        chain_episodes=chain_episodes,
    )
    return TransformedEnv(
        base, FlattenObservation(-2, -1, in_keys=["achieved_goal", "desired_goal"])
    )


def dense_goal_reward(td):
    """``-sum_k ||achieved_k - goal_k||`` of relabelled flat samples (the env's ``"sum"`` reward)."""
    diff = td.get(("next", "achieved_goal")) - td.get("desired_goal")
    return -torch.linalg.vector_norm(diff.unflatten(-1, (-1, 2)), dim=-1).sum(-1, keepdim=True)


def random_rollout(env, steps: int, seed: int):
    """``steps`` uniformly random actions (auto-reset), seeded: the pre-training data."""
    env.set_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    low, high = env.action_spec.space.low, env.action_spec.space.high

    def policy(td):
        u = torch.rand(env.action_spec.shape, generator=gen)
        return td.set("action", low + (high - low) * u)

    return env.rollout(steps, policy, break_when_any_done=False)


class FlatGaussianHead(nn.Module):
    """``GoalConditionedMLP`` -> ``(loc, scale)`` for a ``TanhNormal`` policy."""

    def __init__(self, mlp: GoalConditionedMLP, init_scale: float = 1.0) -> None:
        super().__init__()
        self.mlp, self.extract = mlp, normal_param_extractor(init_scale)

    def forward(self, observation, goal):
        return self.extract(self.mlp(observation, goal))


class Agent:
    """Everything that learns, built from the config: networks, SAC loss, buffer, goal space."""

    def __init__(self, cfg: Config, pretrain) -> None:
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
            mlp = dict(num_cells=cfg.flat_num_cells, depth=3)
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
                GoalConditionedMLP(obs_norm, goal_norm, 1, action_dim=act_dim, **mlp),
                in_keys=["observation", "desired_goal", "action"],
            )
            self.rb = HERReplayBuffer(
                dense_goal_reward,
                her_ratio=cfg.her_ratio,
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
        self.goal_generator = torch.Generator() if cfg.num_workers == 1 else None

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
        return {
            "loss": self.loss.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "rb_rng": self.rb._rng.get_state(),
            "density": None if self.density is None else self.density.state_dict(),
        }

    def load_state_dict(self, state: dict) -> None:
        self.loss.load_state_dict(state["loss"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.rb._rng.set_state(state["rb_rng"])
        if self.density is not None:
            self.density.load_state_dict(state["density"])


class NonFiniteLossError(RuntimeError):
    """A SAC loss that is NaN or infinite: the run stops instead of training on."""


def init_networks(agent: Agent, run_dir: str | Path) -> int:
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


def permanence(cfg: Config) -> dict:
    """The ``make_smorl_env`` options of ``--slot-permanence`` (learned slots only)."""
    if cfg.representation != "slots" or not cfg.slot_permanence:
        return {}
    return {"slot_permanence": cfg.slot_permanence, "permanence_alpha": cfg.alpha}


def pretrain_data(cfg: Config) -> dict:
    """Random-action rollouts: slots for the goal density (attention), states for the normalisers."""
    seed = cfg.seed + 17
    if cfg.policy == "attention":
        env = make_smorl_env(
            cfg.n_objects,
            mode=cfg.mode,
            representation=cfg.representation,
            encoder=cfg.encoder or None,
            slot_presence=cfg.slot_presence,
            **permanence(cfg),
            max_episode_steps=horizon(cfg),
            **env_options(cfg),
            hand_start=cfg.hand_start,
        )
        td = random_rollout(env, cfg.pretrain_steps, seed)
        out = {"slots": td["next", "slots"].select("what", "where", "present")}
        if not out["slots"]["present"].any(-1).all():
            raise ValueError(
                f"The slot encoder {cfg.encoder} finds no present slot in some of the "
                f"{cfg.pretrain_steps} pre-training frames under --slot-presence "
                f"{cfg.slot_presence}: SMORL needs one in every frame to make goals of. Use an "
                "encoder trained on this env (examples/pretrain_slots.py) or --slot-presence area."
            )
    else:
        env = make_flat_env(cfg, cfg.n_objects, cfg.flat_episode_steps, cfg.hand_start)
        td = random_rollout(env, cfg.pretrain_steps, seed)
        out = {"data": td}
    out["action_spec"] = env.action_spec.clone()
    half = torch.as_tensor(env.base_env.object_range, dtype=torch.float32)
    center = torch.as_tensor(TABLE_CENTER, dtype=torch.float32)
    out["object_area"] = (center - half, center + half)  # where pucks start and goals lie
    env.close()
    return out


def train_env_factory(cfg: Config, agent: Agent):
    """A picklable env constructor (multi-process collectors spawn their workers)."""
    if cfg.policy == "flat":
        return functools.partial(
            make_flat_env,
            cfg,
            cfg.n_objects,
            cfg.flat_episode_steps,
            cfg.hand_start,
            chain_subgoals(cfg),
        )
    return functools.partial(
        make_smorl_env,
        cfg.n_objects,
        mode=cfg.mode,
        representation=cfg.representation,
        encoder=cfg.encoder or None,
        slot_presence=cfg.slot_presence,
        **permanence(cfg),
        max_episode_steps=horizon(cfg),
        **env_options(cfg),
        hand_start=cfg.hand_start,
        chain_episodes=chain_subgoals(cfg),
        density=agent.density,
        goal_separation=cfg.goal_separation,
        reward=MatchingReward(
            alpha=cfg.alpha, r_no_goal=cfg.r_no_goal, slots_key="slots", goal_key="goal"
        ),
        generator=agent.goal_generator,
    )


def make_collector(cfg: Config, agent: Agent, env_steps_done: int):
    steps = episode_steps(cfg)
    per_batch = steps * cfg.num_workers
    remaining = max(cfg.steps - env_steps_done, 0)
    kwargs = dict(
        frames_per_batch=per_batch,
        total_frames=math.ceil(remaining / per_batch) * per_batch,
        init_random_frames=max(0, cfg.warmup_steps - env_steps_done)
        if cfg.warmup_policy == "random"
        else 0,
        reset_at_each_iter=True,
        auto_register_policy_transforms=False,
    )
    factory = train_env_factory(cfg, agent)
    if cfg.num_workers == 1:
        return Collector(factory(), agent.actor, **kwargs)
    return MultiSyncCollector(
        [factory] * cfg.num_workers, agent.actor, cat_results="stack", **kwargs
    )


class Evaluator:
    """Composition (attention) or full-goal (flat) test episodes on ``--eval-n-objects`` pucks."""

    def __init__(self, cfg: Config, agent: Agent) -> None:
        self.cfg, self.agent = cfg, agent
        n = cfg.eval_n_objects or cfg.n_objects
        self.max_steps = eval_steps(cfg, n)
        self.generator = torch.Generator()
        if cfg.policy == "attention":
            self.env = make_smorl_env(
                n,
                mode=cfg.mode,
                representation=cfg.representation,
                encoder=cfg.encoder or None,
                slot_presence=cfg.slot_presence,
                **permanence(cfg),
                max_episode_steps=self.max_steps,
                **env_options(cfg),
            )
            slots = self.env.transform[0]
            if cfg.representation == "gt":
                goal_slots_fn = slots.goal_slots
            else:  # the goal image through the encoder
                goal_slots_fn = functools.partial(_encode_goal_image, slots)
            self.composer = SubgoalComposer(
                self.env,
                agent.actor,
                goal_slots_fn,
                reward=agent.reward,
                horizon=horizon(cfg),
                stop_when_solved=cfg.eval_stop_when_solved if cfg.eval_protocol == "ours" else None,
                max_steps=self.max_steps,
                protocol=cfg.eval_protocol,
                # the hand's start pose: the arm's slot at reset (ground truth: slot 0); a
                # learned slot set does not say which slot is the arm
                start_subgoals_fn=arm_subgoal
                if cfg.eval_protocol == "authors" and cfg.representation == "gt"
                else None,
                generator=self.generator,
            )
        else:
            self.env = make_flat_env(cfg, n, self.max_steps)

    def __call__(
        self, env_steps: int, exploration_type: ExplorationType = ExplorationType.DETERMINISTIC
    ) -> dict[str, float]:
        seed = self.cfg.seed + 10**6 + env_steps  # the same episodes after a resume
        self.env.set_seed(seed)
        self.generator.manual_seed(seed)
        if self.cfg.policy == "attention":
            return self.composer.evaluate(self.cfg.eval_episodes, exploration_type)
        final, initial, success = [], [], []
        with torch.no_grad(), set_exploration_type(exploration_type):
            for _ in range(self.cfg.eval_episodes):
                td = self.env.rollout(self.max_steps, self.agent.actor)
                initial.append(td["object_distance"][0].mean())
                final.append(td["next", "object_distance"][-1].mean())
                success.append(td["next", "is_success"][-1].float().all().float())
        return {
            "avg_final_distance": float(torch.stack(final).mean()),
            "passive_distance": float(torch.stack(initial).mean()),
            "success_rate": float(torch.stack(success).mean()),
        }

    def close(self) -> None:
        self.env.close()


def _encode_goal_image(slot_transform, td):
    """The goal image's slots: the slot encoder on ``"goal_pixels"`` (visual SMORL)."""
    goal = td.select("goal_pixels").rename_key_("goal_pixels", "pixels")
    return slot_transform(goal).get("slots")


def non_finite_message(err: Exception, run: dict, cfg: Config, checkpoint: Path) -> str:
    """What a run that met a non-finite SAC loss says: the env step, the last good checkpoint."""
    where = f"{err}, after env step {run['env_steps']} ({run['updates']} updates done)"
    saved = run.get("checkpoint_env_steps")
    if saved is None:
        return (
            f"{where}; no checkpoint was written yet: start again in a new --logdir, e.g. with "
            "--precision fp32 or a smaller --lr"
        )
    return (
        f"{where}; the last good checkpoint is {checkpoint} (env step {saved}): continue from it "
        f"with --resume --logdir {cfg.logdir} --precision fp32 (a resumed run repeats the same "
        "batches, so change the precision), or start a new --logdir with other settings"
    )


def main(argv: list[str] | None = None) -> dict:
    cfg = parse_config(argv)
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    if cfg.representation == "slots":
        # a clear error before anything is written
        make_slot_transform("slots", cfg.encoder, presence=cfg.slot_presence)
    pretrain = pretrain_data(cfg)  # it checks the encoder's slots, before anything is written
    agent = Agent(cfg, pretrain)
    init_env_steps = 0  # a resumed run gets its networks from its own checkpoint
    if cfg.init_from and not cfg.resume:
        init_env_steps = init_networks(agent, cfg.init_from)  # before anything is written
    prepare_logdir(cfg, cfg.logdir, cfg.resume, RESUMABLE)
    evaluator = Evaluator(cfg, agent)
    run = {"env_steps": 0, "episodes": 0, "updates": 0, "update_credit": 0.0, "rows": []}
    run["init_from_env_steps"] = init_env_steps
    run.update(wall_time_s=0.0, collect_s=0.0, update_s=0.0, eval_s=0.0)
    checkpoint = cfg.logdir / "checkpoint"
    state = torch.load(checkpoint / "state.pt", weights_only=False) if cfg.resume else None
    if state is not None:
        run = state["run"]
    run["precision"] = "fp32" if agent.autocast_dtype is None else "bf16"  # what auto resolved to
    collector = make_collector(cfg, agent, run["env_steps"])
    if state is not None:  # after building the collector, which may draw random numbers
        agent.load_state_dict(load_checkpoint(checkpoint, {"replay_buffer": agent.rb})["agent"])

    def reseed() -> None:  # at the start and at every checkpoint, as a resumed run does
        collector.set_seed(cfg.seed + 1000 * run["episodes"])
        if agent.goal_generator is not None:
            agent.goal_generator.manual_seed(cfg.seed + 1000 * run["episodes"] + 1)

    reseed()
    log = ProgressLog(cfg.logdir / "progress.csv", COLUMNS, rows=run["rows"])
    start = time.perf_counter() - run["wall_time_s"]
    name = f"{cfg.representation}_{cfg.policy}_{cfg.n_objects}obj"
    bar = tqdm(total=cfg.steps, initial=run["env_steps"], disable=not cfg.progress, desc=name)
    stats: dict = {}
    t_collect = time.perf_counter()
    for batch in collector:
        frames = batch.numel()
        agent.rb.extend(batch.exclude(*NOT_STORED))
        run["collect_s"] += time.perf_counter() - t_collect
        run["env_steps"] += frames
        run["episodes"] += int(batch["next", "done"].sum())
        if run["env_steps"] > cfg.warmup_steps:
            run["update_credit"] += cfg.utd * frames
            n_updates = int(run["update_credit"])
            run["update_credit"] -= n_updates
            t0 = time.perf_counter()
            try:
                stats = agent.update(n_updates)
            except NonFiniteLossError as err:
                collector.shutdown()
                evaluator.close()
                raise NonFiniteLossError(non_finite_message(err, run, cfg, checkpoint)) from err
            run["update_s"] += time.perf_counter() - t0
            run["updates"] += n_updates
            if cfg.num_workers > 1:
                collector.update_policy_weights_()
        bar.update(frames)
        done = run["env_steps"] >= cfg.steps
        if run["env_steps"] % cfg.eval_every < frames or done:
            t0 = time.perf_counter()
            ev = evaluator(run["env_steps"])
            run["eval_s"] += time.perf_counter() - t0
            run["wall_time_s"] = time.perf_counter() - start
            log.append(
                {
                    **run,
                    **ev,
                    **{k: stats.get(k, math.nan) for k in LOSS_STATS},
                    "env_steps_per_s": run["env_steps"] / max(run["collect_s"], 1e-9),
                    "updates_per_s": run["updates"] / max(run["update_s"], 1e-9),
                }
            )
            run["rows"] = log.rows
            plot_distance_runs([cfg.logdir], cfg.logdir / "progress.png", title=name)
            bar.set_postfix(
                dist=f"{ev['avg_final_distance']:.3f}",
                passive=f"{ev['passive_distance']:.3f}",
                **{k: f"{v:.3f}" for k, v in stats.items()},
            )
        if (cfg.checkpoint_every and run["env_steps"] % cfg.checkpoint_every < frames) or done:
            run["wall_time_s"] = time.perf_counter() - start
            run["checkpoint_env_steps"] = run["env_steps"]
            save_checkpoint(
                checkpoint, {"replay_buffer": agent.rb}, {"agent": agent.state_dict(), "run": run}
            )
            reseed()
        if done:
            break
        t_collect = time.perf_counter()
    bar.close()
    collector.shutdown()
    evaluator.close()
    summary = {k: v for k, v in run.items() if k != "rows"}
    summary["last"] = run["rows"][-1] if run["rows"] else None
    (cfg.logdir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


if __name__ == "__main__":
    main()
