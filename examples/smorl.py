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
(``SubgoalComposer``: the goal's sub-goals one at a time, H steps each, skipping solved ones;
``--eval-protocol authors``: the authors' protocol), ``flat`` with the full goal, both for
``(2 (N + 1) - 1) H`` steps; write ``progress.csv`` (average final object distance, the passive
policy's, success) and ``progress.png``. A non-finite SAC loss stops the run with an error that
names the last good checkpoint.

The config, the learner, the envs and the evaluation live in ``torchrl_oc.smorl``
(``SMORLConfig``, ``SMORLAgent``, ``torchrl_oc.smorl.builders``, ``SMORLEvaluator``); this script
is the loop. Every committed run is a preset (``examples/presets/smorl/NAME.json``, named as its
folder in ``benchmarks/results/smorl/``).

Usage::

    python examples/smorl.py --preset authors --logdir runs/smorl/authors/seed0
    python examples/smorl.py --preset gt_attention_3obj_reachable_rimclamp_350k --seed 1 --logdir ...
    python examples/smorl.py --n-objects 3 --steps 60000 --logdir runs/smorl/gt_attention_3obj/seed0
    python examples/smorl.py ... --resume      # continue a killed run from its last checkpoint
    python examples/smorl.py --n-objects 2 ... --init-from RUN_DIR  # start from another run's networks
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import torch
from tqdm.auto import tqdm

from torchrl_oc.collectors import check_collector, resolve_collector
from torchrl_oc.smorl import (
    NonFiniteLossError,
    SMORLAgent,
    SMORLConfig,
    SMORLEvaluator,
    init_networks,
    make_collector,
    make_slot_transform,
    pretrain_data,
)
from torchrl_oc.smorl import parse_config as parse_smorl_config
from torchrl_oc.smorl.agent import LOSS_STATS, NOT_STORED
from torchrl_oc.smorl.config import RESUMABLE
from torchrl_oc.smorl.plot import plot_distance_runs
from torchrl_oc.utils import ProgressLog
from torchrl_oc.utils.cli import load_presets
from torchrl_oc.utils.loggers import make_logger
from torchrl_oc.utils.run_dir import load_checkpoint, prepare_logdir, save_checkpoint

#: progress.csv's columns, one row per evaluation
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
#: the presets (``--preset NAME``): one JSON file per committed run, named as its results folder
PRESETS = Path(__file__).resolve().parent / "presets" / "smorl"


def parse_config(argv: list[str] | None = None) -> SMORLConfig:
    """The run's config from the command line, ``--preset NAME`` included."""
    return parse_smorl_config(
        argv, presets=load_presets(PRESETS), description=__doc__.splitlines()[0]
    )


def non_finite_message(err: Exception, run: dict, cfg: SMORLConfig, checkpoint: Path) -> str:
    """What a run that met a non-finite SAC loss says: the env step, the last good checkpoint."""
    where = f"{err}, after env step {run['env_steps']} ({run['updates']} updates done)"
    if not (checkpoint / "state.pt").exists():
        return (
            f"{where}; no checkpoint was written yet: start again in a new --logdir, e.g. with "
            "--precision fp32 or a smaller --lr"
        )
    saved = run.get("checkpoint_env_steps")  # absent in a run resumed from an older checkpoint
    at = "" if saved is None else f" (env step {saved})"
    return (
        f"{where}; the last good checkpoint is {checkpoint}{at}: continue from it "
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
    agent = SMORLAgent(cfg, pretrain)
    init_env_steps = 0  # a resumed run gets its networks from its own checkpoint
    if cfg.init_from and not cfg.resume:
        init_env_steps = init_networks(agent, cfg.init_from)  # before anything is written
    check_collector(cfg.collector, cfg.num_workers)  # Ray and its cluster, before writing
    prepare_logdir(cfg, cfg.logdir, cfg.resume, RESUMABLE)
    evaluator = SMORLEvaluator(cfg, agent)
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
    remote = resolve_collector(cfg.collector, cfg.num_workers) != "local"
    if remote:  # the workers hold the weights the policy had when the collector was built
        collector.update_policy_weights_()

    def reseed() -> None:  # at the start and at every checkpoint, as a resumed run does
        collector.set_seed(cfg.seed + 1000 * run["episodes"])
        if agent.goal_generator is not None:
            agent.goal_generator.manual_seed(cfg.seed + 1000 * run["episodes"] + 1)

    reseed()
    name = f"{cfg.representation}_{cfg.policy}_{cfg.n_objects}obj"
    logger = make_logger(cfg.logger, cfg.logdir, f"{name}_seed{cfg.seed}")
    log = ProgressLog(cfg.logdir / "progress.csv", COLUMNS, rows=run["rows"], logger=logger)
    start = time.perf_counter() - run["wall_time_s"]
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
            if remote:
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
