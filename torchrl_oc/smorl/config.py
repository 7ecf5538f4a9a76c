"""The settings of a SMORL run (``examples/smorl.py``): the config dataclass and its checks.

Every field is one command-line flag (``--help`` prints its docstring, default and choices);
:func:`parse_config` builds a config from flags and presets, :func:`check_config` refuses bad
combinations before anything is written, and the small helpers below derive what several
pieces need (H, the evaluation length, the env options).
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

from torchrl_oc.utils.cli import parse_dataclass
from torchrl_oc.utils.run_options import CollectorKind, LoggerKind, NumWorkers

__all__ = [
    "RESUMABLE",
    "WORKSPACES",
    "SMORLConfig",
    "chain_subgoals",
    "check_config",
    "env_options",
    "episode_steps",
    "eval_steps",
    "horizon",
    "parse_config",
    "permanence",
]

#: ``--workspace``: MultiObjectRearrange's ``hand_range`` / ``rim_range`` (``None``: the env's
#: defaults) and, where given, ``object_range``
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
#: options that may differ between a run and its resumption (``--resume``)
RESUMABLE = frozenset(
    {
        "steps",
        "resume",
        "checkpoint_every",
        "num_workers",
        "collector",
        "logger",
        "progress",
        "compile",
        "precision",
    }
)


@dataclasses.dataclass
class SMORLConfig:
    """Settings of a SMORL (or flat SAC + HER) run of ``examples/smorl.py``, one field a flag.

    The defaults are sized for 2 CPU cores; ``examples/presets/smorl/*.json`` hold the settings
    of each committed run (``--preset NAME``). :func:`check_config` checks a config before
    anything is written.

    Examples:
        >>> cfg = parse_config(["--n-objects", "2", "--eval-protocol", "authors"])
        >>> cfg.n_objects, cfg.eval_protocol, horizon(cfg), eval_steps(cfg, 2)
        (2, 'authors', 20, 100)
    """

    representation: Literal["gt", "slots"] = "gt"
    """gt (simulator state) or slots (pre-trained slot encoder, --encoder)"""
    encoder: str = ""
    """slot model checkpoint for --representation slots"""
    slot_presence: Literal["objects", "area"] = "objects"
    """which learned slots are present (goals, sub-goals, attention): objects (the largest mask
    somewhere, not spread like the background) or area (every slot covering 0.2 % of the image,
    the background's and empty slots included)"""
    slot_permanence: int = 0
    """learned slots: hold a slot that vanished (a puck under the gripper) for up to this many
    steps (torchrl_oc.transforms.SlotPermanence, matched by what within --alpha); 0: off. Seen
    from the top the gripper hides the puck it pushes (benchmarks/results/slot_matching.json)"""
    policy: Literal["attention", "flat"] = "attention"
    """attention (SMORL) or flat (SAC + HER on the state vector)"""
    n_objects: int = 3
    """pucks in training, 1 to 4"""
    eval_n_objects: int = 0
    """pucks in evaluation (0: as in training); attention policies only"""
    mode: Literal["rearrange", "push"] = "rearrange"
    """rearrange (random starts) or push (fixed starts)"""
    steps: int = 60000
    """training env steps, warm-up included"""
    seed: int = 0
    """seeds torch, the envs, the buffer and the goals"""
    logdir: Path = Path("runs/smorl")
    """where config.json, progress.csv, progress.png and checkpoint/ go"""
    num_workers: NumWorkers = 1
    logger: LoggerKind = "csv"
    collector: CollectorKind = "auto"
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
    warmup_policy: Literal["random", "policy"] = "random"
    """who acts in the warm-up: random (uniform actions) or policy (the untrained policy, as the
    SMORL release; benchmarks/smorl_exploration.py compares them)"""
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
    """the policy's initial TanhNormal scale (the SMORL release: 0.2;
    benchmarks/smorl_exploration.py measures how often an untrained policy moves a puck)"""
    hand_start: Literal["fixed", "random"] = "fixed"
    """where the gripper starts a training episode: fixed (the env's start pose) or random
    (uniform in the gripper's box, to teach the policy to act from where an earlier sub-goal
    left the arm); evaluation starts fixed"""
    chain_subgoals: int = 1
    """training episodes (sub-goals) per physical reset (MultiObjectRearrange's chain_episodes):
    above 1 a new sub-goal goes on from where the last one left the arm and the pucks, as the
    later attempts of evaluation by composition do; 0: 2N - 1, one composition's worth"""
    workspace: Literal["table", "reachable", "inset", "authors"] = "table"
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
    rim_clamp; without it such pucks can go through the rims, benchmarks/results/
    multi_object_rearrange_rims.json)"""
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
    aggregation: Literal["attention", "concat"] = "attention"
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
    """MLP width of the flat networks (the policy's; the critic's too unless --flat-q-num-cells)"""
    flat_q_num_cells: int = 0
    """MLP width of the flat critic; 0: --flat-num-cells (the SMORL release's SAC baseline: 512,
    with 256 for the policy)"""
    flat_depth: int = 3
    """hidden layers of the flat networks (the SMORL release's SAC baseline: 4)"""
    flat_env_goal_ratio: float = 0.0
    """flat: share of replay samples, beside --her-ratio's future goals, relabelled with a goal
    of the env's goal distribution (MultiObjectRearrangeEnv.sample_goals; the SMORL release's
    SAC baseline: 0.5 env goals, 0.4 future, 0.1 kept); --her-ratio + this <= 1"""
    goal_density: Literal["pooled", "per_object", "uniform"] = "pooled"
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
    fp32 (benchmarks/results/smorl/README.md compares a bf16 and an fp32 run); a non-finite
    SAC loss stops the run with an error naming the last good checkpoint"""
    progress: bool = True
    """show a tqdm bar"""


def _choices() -> dict[str, tuple]:
    """The choices of every ``Literal`` field of :class:`SMORLConfig`."""
    hints = typing.get_type_hints(SMORLConfig)
    return {
        name: typing.get_args(hint)
        for name, hint in hints.items()
        if typing.get_origin(hint) is Literal
    }


def check_config(cfg: SMORLConfig, parser) -> None:
    """Refuse a bad config with ``parser.error(message)`` (the option and the fix)."""
    for name, valid in _choices().items():  # for configs built in code (tyro checks flags)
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
    if not 0 <= cfg.flat_env_goal_ratio <= 1 - cfg.her_ratio + 1e-9:
        parser.error(
            f"--flat-env-goal-ratio must be in [0, 1 - --her-ratio] = [0, {1 - cfg.her_ratio:g}]"
            f" (the shares of env goals and future goals add up), got {cfg.flat_env_goal_ratio}"
        )
    if cfg.flat_depth < 1 or cfg.flat_q_num_cells < 0:
        parser.error(
            f"--flat-depth must be >= 1 and --flat-q-num-cells >= 0 (0: --flat-num-cells), got "
            f"{cfg.flat_depth} and {cfg.flat_q_num_cells}"
        )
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


def parse_config(
    argv: list[str] | None = None,
    *,
    presets: Mapping[str, Mapping[str, Any]] | None = None,
    description: str | None = None,
) -> SMORLConfig:
    """A checked :class:`SMORLConfig` from command-line flags (and ``--preset NAME``)."""
    return parse_dataclass(
        SMORLConfig,
        argv,
        description=description or "SMORL: SAC with goal-conditioned attention over slots.",
        check=check_config,
        presets=presets,
    )


def horizon(cfg: SMORLConfig) -> int:
    """H, steps per sub-goal (``--horizon``; 0: 20 for rearrange, 15 for push)."""
    return cfg.horizon or (20 if cfg.mode == "rearrange" else 15)


def chain_subgoals(cfg: SMORLConfig) -> int:
    """Training episodes per physical reset (``--chain-subgoals``; 0: one composition's worth)."""
    return cfg.chain_subgoals or 2 * cfg.n_objects - 1


def env_options(cfg: SMORLConfig) -> dict:
    """The ``MultiObjectRearrange`` options of training and evaluation envs alike."""
    return {
        "action_scale": cfg.action_scale,
        "rim_clamp": cfg.rim_clamp,
        "n_substeps": cfg.n_substeps,
        **WORKSPACES[cfg.workspace],
    }


def episode_steps(cfg: SMORLConfig) -> int:
    """Training episode length: one sub-goal (attention) or ``--flat-episode-steps``."""
    return horizon(cfg) if cfg.policy == "attention" else cfg.flat_episode_steps


def eval_steps(cfg: SMORLConfig, n_objects: int) -> int:
    """Steps of an evaluation episode: ``(2 (N + 1) - 1) H``."""
    return (2 * (n_objects + 1) - 1) * horizon(cfg)


def permanence(cfg: SMORLConfig) -> dict:
    """The ``make_smorl_env`` options of ``--slot-permanence`` (learned slots only)."""
    if cfg.representation != "slots" or not cfg.slot_permanence:
        return {}
    return {"slot_permanence": cfg.slot_permanence, "permanence_alpha": cfg.alpha}
