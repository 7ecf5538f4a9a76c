"""DDPG + HER with causal action influence: bonus, active exploration and prioritized replay.

Reproduces the RL experiments of thesis ch. 5.4 / Seitzer, Schölkopf & Martius, "Causal
Influence Detection for Improving Efficiency in Reinforcement Learning", NeurIPS 2021,
https://arxiv.org/abs/2106.03443, with torchrl's ``DDPGLoss`` (+ HER's target clipping and
action penalty), ``SoftUpdate`` and collectors, and the CAI pieces of ``torchrl_oc.cai``:

====================  =================================================================
``--variant``         what changes against DDPG + HER
====================  =================================================================
``her``               nothing (the baseline)
``per``               prioritized replay on TD errors (torchrl's ``PrioritizedSampler``)
``bonus``             reward ``+ 0.2 * clip(C(s'), 0, 2)``, total clipped to <= 0
``act``               exploratory actions are the CAI-argmax of 32 candidates
``prio``              episodes replayed with priority ``1 / rank`` of their total CAI
``all``               bonus + act + prio
``intrinsic``         reward ``clip(C(s'), 0, 10)`` only, no task reward
====================  =================================================================

The loop, per iteration: collect one episode per env, update the normalisers, score and store it
(``CAITrainer.extend``, which also trains the CAI model and rescores the buffer on the reference
schedule), take 20 DDPG updates per episode, each followed by a soft target update (as in the
authors' release, ``martius-lab/cid-in-rl``; ``--target-update episode`` moves the targets once
per episode instead); every ``--eval-every``
episodes run deterministic test episodes and write ``progress.csv`` and ``progress.png``. After
every CAI model-training call, ``cai_calls.csv`` gets a row of held-out checks of the new model
(detection AUC / AP on labelled episodes, held-out NLL, the share of stored episodes that moved
the object; :class:`torchrl_oc.cai.CAICallDiagnostics`).

The config, the agent and the collector live in :mod:`torchrl_oc.cai.ddpg_her`; this script is
the loop. A headline run is a preset (``examples/presets/cai_ddpg_her/NAME.json``, named as its
results folder under ``benchmarks/results/cai_rl/FetchPickAndPlace/``); ``--help`` lists them.

Usage::

    python examples/cai_ddpg_her.py --preset release --seed 0 --logdir runs/cai/release/seed0
    python examples/cai_ddpg_her.py --variant all --episodes 3000 --logdir runs/cai/all/seed0
    python examples/cai_ddpg_her.py --variant all --episodes 3000 --logdir runs/cai/all/seed0 \
        --resume                          # continue a killed run from its last checkpoint
"""

from __future__ import annotations

import json
import time

import torch
from tqdm.auto import tqdm

from torchrl_oc.cai import CALL_COLUMNS, NonFiniteError
from torchrl_oc.cai.ddpg_her import (
    COLUMNS,
    LEGACY_DEFAULTS,
    RESUMABLE,
    Agent,
    make_collector,
    make_diagnostics,
    parse_config,
    stop_message,
)
from torchrl_oc.collectors import check_collector, resolve_collector
from torchrl_oc.envs import make_env
from torchrl_oc.utils import ProgressLog, evaluate_goal_policy
from torchrl_oc.utils.loggers import make_logger
from torchrl_oc.utils.plot import plot_runs
from torchrl_oc.utils.run_dir import load_checkpoint, prepare_logdir, save_checkpoint


def main(argv: list[str] | None = None) -> dict:
    cfg = parse_config(argv, description=__doc__.splitlines()[0])
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    check_collector(cfg.collector, cfg.num_workers)  # Ray and its cluster, before writing
    prepare_logdir(cfg, cfg.logdir, cfg.resume, RESUMABLE, LEGACY_DEFAULTS)
    eval_env = make_env(cfg.env)
    agent = Agent(cfg, eval_env)
    run = {"episodes": 0, "env_steps": 0, "updates": 0, "wall_time_s": 0.0, "rows": []}
    checkpoint = cfg.logdir / "checkpoint"
    state = torch.load(checkpoint / "state.pt", weights_only=False) if cfg.resume else None
    if state is not None:
        run = state["run"]
    collector = make_collector(cfg, agent, run["episodes"])
    if state is not None:  # after building the collector, which may draw random numbers
        load_checkpoint(checkpoint, {"replay_buffer": agent.rb})
        agent.load_state_dict(state["agent"])
    remote = resolve_collector(cfg.collector, cfg.num_workers) != "local"
    if remote:  # the workers hold the weights the policy had when the collector was built
        collector.update_policy_weights_()
    collector.set_seed(cfg.seed + 1000 * run["episodes"])
    logger = make_logger(cfg.logger, cfg.logdir, f"{cfg.variant}_seed{cfg.seed}")
    log = ProgressLog(cfg.logdir / "progress.csv", COLUMNS, rows=run["rows"], logger=logger)
    diagnostics = make_diagnostics(cfg, agent, eval_env)
    if diagnostics is not None:
        calls = ProgressLog(cfg.logdir / "cai_calls.csv", CALL_COLUMNS, rows=run.get("cai_calls"))
    start = time.perf_counter() - run["wall_time_s"]
    bar = tqdm(
        total=cfg.episodes, initial=run["episodes"], disable=not cfg.progress, desc=cfg.variant
    )
    stats: dict = {}
    last_checkpoint = run["episodes"] if state is not None else None
    try:
        for batch in collector:
            n_episodes = int(batch["next", "done"].sum())
            train_calls = agent.cai.train_calls if agent.cai is not None else 0
            agent.store(batch)
            if diagnostics is not None and agent.cai.train_calls > train_calls:
                calls.append(diagnostics(agent.cai))  # held-out checks of the new model
                run["cai_calls"] = calls.rows
            run["episodes"] += n_episodes
            run["env_steps"] += batch.numel()
            if run["episodes"] > cfg.warmup_episodes:  # updates start after the warm-up
                beta = None
                if cfg.variant == "per":  # 0.4 -> 1 over the run
                    beta = 0.4 + 0.6 * min(1.0, run["episodes"] / cfg.episodes)
                stats = agent.update(cfg.updates_per_episode * n_episodes, beta)
                run["updates"] += cfg.updates_per_episode * n_episodes
                if remote:
                    collector.update_policy_weights_()
            bar.update(n_episodes)
            if run["episodes"] % cfg.eval_every < n_episodes or run["episodes"] >= cfg.episodes:
                eval_env.set_seed(cfg.seed + 10**6 + run["episodes"])  # the same after a resume
                ev = evaluate_goal_policy(
                    eval_env,
                    agent.actor,
                    cfg.eval_episodes,
                    max_steps=cfg.max_episode_steps,
                    scorer=agent.eval_scorer
                    if agent.cai is not None and agent.cai.model_trained
                    else None,
                )
                run["wall_time_s"] = time.perf_counter() - start
                log.append({**run, **ev})
                run["rows"] = log.rows
                plot_runs(
                    [cfg.logdir], cfg.logdir / "progress.png", title=f"{cfg.env}: {cfg.variant}"
                )
                bar.set_postfix(
                    success=f"{ev['success_rate']:.2f}", **{k: f"{v:.3f}" for k, v in stats.items()}
                )
            if cfg.checkpoint_every and (
                run["episodes"] % cfg.checkpoint_every < n_episodes
                or run["episodes"] >= cfg.episodes
            ):
                run["wall_time_s"] = time.perf_counter() - start
                save_checkpoint(
                    checkpoint,
                    {"replay_buffer": agent.rb},
                    {"agent": agent.state_dict(), "run": run},
                )
                collector.set_seed(cfg.seed + 1000 * run["episodes"])  # as a resumed run does
                last_checkpoint = run["episodes"]
            if run["episodes"] >= cfg.episodes:
                break
    except NonFiniteError as err:  # stop before a NaN reaches the weights or a sampler
        bar.close()
        collector.shutdown()
        eval_env.close()
        raise SystemExit(stop_message(cfg, run, err, last_checkpoint)) from err
    bar.close()
    collector.shutdown()
    eval_env.close()
    summary = {**run, "cai_history": agent.cai.history if agent.cai is not None else []}
    summary.pop("rows")
    summary.pop("cai_calls", None)
    (cfg.logdir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


if __name__ == "__main__":
    main()
