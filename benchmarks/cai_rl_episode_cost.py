"""Wall-clock per training episode of examples/cai_ddpg_her.py, split into phases (issue 7, Speed).

The issue's goal is that a CAI-all episode (reward bonus + causal action exploration +
CAI-prioritized replay, Seitzer, Schölkopf & Martius 2021, https://arxiv.org/abs/2106.03443)
costs at most twice a DDPG+HER episode, model training and rescoring included. This script runs
the real training loop, ``main()`` of ``examples/cai_ddpg_her.py`` with the release config, for a
short slice (``--episodes``, default 320: the 200 warm-up episodes, the model's first training call
at episode 199 and its second at 299, 120 training episodes, evaluations and checkpoints at 100,
200 and 300), and times its phases by wrapping the functions that do them (exclusive times: a
phase nested in another is not counted twice):

==================  ==============================================================================
``collection``      ``Collector.rollout``: env steps and the policy (with exploration noise)
``cai_candidates``  ``CausalActionExploration._cai_argmax``: scoring the K exploration candidates
``store``           ``Agent.store`` less the scoring: normalisers, ``rb.extend``, sampler priorities
``score_new``       ``CAITrainer.score``: ``C(s_t)``, ``C(s_{t+1})`` of a new episode
``ddpg_sample``     ``HERReplayBuffer.sample``: sampler, HER relabelling, CAI bonus
``ddpg_update``     ``Agent.update`` less the sampling: loss, backward, Adam, target updates
``model_train``     ``CAITrainer.train``: the transition-model gradient steps
``rescore``         ``CAITrainer.rescore``: the whole buffer after each training call (or the
                    latest episodes, ``--cai-rescore-latest-episodes``)
``evaluation``      ``evaluate_goal_policy``: the 50 test episodes (and their CAI scores)
``logging``         ``plot_runs`` after each evaluation
``checkpoint``      ``save_checkpoint``: buffer, models, optimisers
``diagnostics``     ``CAICallDiagnostics``: the held-out checks after each model-training call
``held_out_data``   ``make_diagnostics``: making those checks' labelled episodes (once per run)
``setup``           the rest of ``main()`` before the first collection (once per run)
``other``           the rest of ``main()`` in the training loop
==================  ==============================================================================

Per variant it reports (i) the mean cost per *training* episode (after the warm-up) of the
per-episode phases, measured in the slice, and (ii) a projection to the full run
(``--project-episodes``, default 3000) in seconds per episode, warm-up included as in the headline
figures: the model's training time per gradient step and the rescoring time per scored state,
measured in the slice, times the schedule's gradient steps (``CAISchedule.total_steps``) and the
states the rescoring calls of the full run score (the buffer size at each call); evaluations and
plots per call times their number; checkpoints by a linear fit of their time against the buffer
size. The model-training and rescoring figures are thus *measured at a realistic buffer size and
amortised over the schedule*, not taken from a 3000-episode run. To keep the slice short, each
training call is timed over at most ``--train-steps-cap`` gradient steps (default 2000 of the
40,000 and 10,000 the schedule asks for at episodes 199 and 299; the cost of a step does not
depend on the weights; ``0`` runs them all).

It also records (``_floor``) the matmul FLOPs of one model step and of one DDPG update with the
single-thread ``torch.mm`` throughput measured here, i.e. the cost of those steps if only their
matrix products took time, and (``_update_anchor``) our DDPG update against stock torchrl's
``DDPGLoss`` + ``Adam`` + ``SoftUpdate`` on the same networks and HER batches.

``--baseline-ref GITREV`` first runs the same measurement on a git worktree of that revision (the
library and the example of that revision, this script), in a subprocess, on the same machine state,
so that the JSON holds before and after side by side. One torch thread::

    python benchmarks/cai_rl_episode_cost.py --baseline-ref 35c37bc

Writes ``benchmarks/results/cai_rl_episode_cost.json`` with the command, the torch version, the
load averages and the thread count.
"""

from __future__ import annotations

import argparse
import cProfile
import dataclasses
import datetime
import json
import os
import platform
import pstats
import runpy
import shutil
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "cai_rl_episode_cost.json"
RELEASE = [
    "--env", "FetchPickAndPlace", "--seed", "0", "--cai-multiplier", "2", "--cai-precision", "fp32",
    "--cai-variance-head", "spectral", "--target-update", "update", "--eval-episodes", "50",
    "--checkpoint-every", "100", "--no-progress",
]  # fmt: skip
PHASES = (
    "collection",
    "cai_candidates",
    "store",
    "score_new",
    "ddpg_sample",
    "ddpg_update",
    "model_train",
    "rescore",
    "evaluation",
    "logging",
    "checkpoint",
    "diagnostics",
    "held_out_data",
    "setup",
    "other",
)
PER_EPISODE = ("collection", "cai_candidates", "store", "score_new", "ddpg_sample", "ddpg_update")


class PhaseTimer:
    """Exclusive wall-clock time per phase, by episode (the number of episodes stored so far)."""

    def __init__(self) -> None:
        self.stack: list[list] = []  # [phase, start, time spent in nested phases]
        self.records: list[tuple[str, int, float]] = []  # (phase, episode, exclusive seconds)
        self.episode = 0
        self.first_collection: float | None = None  # perf_counter at the first collection

    def wrap(self, owner, name: str, phase: str, after=None) -> None:
        original = getattr(owner, name, None)
        if original is None:
            return
        timer = self

        def wrapped(*args, **kwargs):
            if phase == "collection" and timer.first_collection is None:
                timer.first_collection = time.perf_counter()
            timer.stack.append([phase, time.perf_counter(), 0.0])
            try:
                return original(*args, **kwargs)
            finally:
                ph, start, nested = timer.stack.pop()
                spent = time.perf_counter() - start
                timer.records.append((ph, timer.episode, spent - nested))
                if timer.stack:
                    timer.stack[-1][2] += spent
                if after is not None:
                    after(args, kwargs)

        wrapped.__wrapped__ = original
        setattr(owner, name, wrapped)


class ExampleRun:
    """What this script needs of ``examples/cai_ddpg_her.py`` at ``code_root``.

    The config, the agent and ``make_env`` come from :mod:`torchrl_oc.cai.ddpg_her` (on
    ``sys.path`` from ``code_root``); :meth:`main` runs the example script itself, as
    ``python examples/cai_ddpg_her.py ARGV`` would, in this process so that its phases can be
    timed (the functions it calls are patched where they are defined, before it imports them).
    A ``--baseline-ref`` older than the library module (the pieces were then in the script) is
    refused: such a revision's figures come from its own copy of this script.
    """

    def __init__(self, code_root: Path) -> None:
        sys.path.insert(0, str(code_root))
        self.script = code_root / "examples" / "cai_ddpg_her.py"
        import torchrl_oc.utils as utils
        import torchrl_oc.utils.plot as plot
        import torchrl_oc.utils.run_dir as run_dir

        if not (code_root / "torchrl_oc" / "cai" / "ddpg_her.py").exists():
            sys.exit(
                f"{code_root} predates torchrl_oc.cai.ddpg_her: to reproduce a measurement of "
                "such a revision, check it out and run its own benchmarks/cai_rl_episode_cost.py"
            )
        from torchrl_oc.cai import ddpg_her

        self.module = ddpg_her
        self.owners = {"evaluate_goal_policy": utils, "plot_runs": plot}
        self.owners["save_checkpoint"] = run_dir
        self.Agent = self.module.Agent
        self.parse_config = self.module.parse_config
        self.make_env = self.module.make_env

    def main(self, argv: list[str]) -> dict:
        saved = sys.argv
        sys.argv = [str(self.script), *argv]
        try:
            runpy.run_path(str(self.script), run_name="__main__")
        finally:
            sys.argv = saved
        logdir = self.parse_config(argv).logdir
        return json.loads((logdir / "summary.json").read_text())


def load_example(code_root: Path) -> ExampleRun:
    return ExampleRun(code_root)


def measure_variant(example, variant: str, args, logdir: Path) -> dict:
    """Run ``main()`` of the example for ``args.episodes`` episodes and time its phases."""
    import torch
    from torchrl.collectors import Collector

    import torchrl_oc.cai.diagnostics as diagnostics_mod
    import torchrl_oc.cai.exploration as exploration
    import torchrl_oc.cai.trainer as trainer_mod
    import torchrl_oc.data.her as her

    timer = PhaseTimer()
    train_calls: list[dict] = []
    checkpoints: list[dict] = []
    agents: list = []

    def count_episode(call_args, _kwargs):
        timer.episode += 1
        if not agents:
            agents.append(call_args[0])

    def note_checkpoint(call_args, _kwargs):
        checkpoints.append(
            {"stored": len(agents[0].rb) if agents else 0, "s": timer.records[-1][2]}
        )

    patched = [
        (Collector, "rollout", "collection", None),
        (exploration.CausalActionExploration, "_cai_argmax", "cai_candidates", None),
        (example.Agent, "store", "store", count_episode),
        (trainer_mod.CAITrainer, "score", "score_new", None),
        (her.HERReplayBuffer, "sample", "ddpg_sample", None),
        (example.Agent, "update", "ddpg_update", None),
        (trainer_mod.CAITrainer, "train", "model_train", None),
        (trainer_mod.CAITrainer, "rescore", "rescore", None),
        (example.owners["evaluate_goal_policy"], "evaluate_goal_policy", "evaluation", None),
        (example.owners["plot_runs"], "plot_runs", "logging", None),
        (example.owners["save_checkpoint"], "save_checkpoint", "checkpoint", note_checkpoint),
        (diagnostics_mod.CAICallDiagnostics, "__call__", "diagnostics", None),
        (example.module, "make_diagnostics", "held_out_data", None),
    ]
    saved = [(owner, name, getattr(owner, name, None)) for owner, name, _, _ in patched]
    for owner, name, phase, after in patched:
        timer.wrap(owner, name, phase, after)
    if args.train_steps_cap:
        # time at most this many gradient steps per training call (the cost per step does not
        # depend on the weights); the projection scales the time per step to the schedule
        timed_train = trainer_mod.CAITrainer.train

        def capped_train(self, steps, *a, **kw):
            return timed_train(self, min(steps, args.train_steps_cap), *a, **kw)

        trainer_mod.CAITrainer.train = capped_train
    argv = [
        *RELEASE,
        *args.extra,
        "--variant",
        variant,
        "--episodes",
        str(args.episodes),
        "--logdir",
        str(logdir),
    ]
    profiler = cProfile.Profile() if args.profile_dir else None
    load_before = os.getloadavg()
    start = time.perf_counter()
    try:
        if profiler is not None:
            profiler.enable()
        summary = example.main(argv)
        if profiler is not None:
            profiler.disable()
    finally:
        for owner, name, original in saved:
            if original is not None:
                setattr(owner, name, original)
    total = time.perf_counter() - start
    load_after = os.getloadavg()
    if profiler is not None:
        args.profile_dir.mkdir(parents=True, exist_ok=True)
        path = args.profile_dir / f"{variant}.prof"
        profiler.dump_stats(path)
        with open(args.profile_dir / f"{variant}.txt", "w") as f:
            pstats.Stats(str(path), stream=f).sort_stats("cumulative").print_stats(80)
            pstats.Stats(str(path), stream=f).sort_stats("tottime").print_stats(60)
    cfg = example.parse_config(argv)
    train_calls = summary.get("cai_history", [])

    totals = defaultdict(float)
    for phase, _, spent in timer.records:
        totals[phase] += spent
    # main() before the first collection (building the env, agent, collector) happens once
    first = timer.first_collection if timer.first_collection is not None else start + total
    before = sum(
        spent for ph, _, spent in timer.records if ph == "held_out_data"
    )  # the only timed phase before the loop
    totals["setup"] = max(0.0, first - start - before)
    totals["other"] = total - sum(totals.values())
    warm = cfg.warmup_episodes
    n_train = cfg.episodes - warm
    per_train_episode = {
        p: sum(s for ph, ep, s in timer.records if ph == p and ep >= warm) / n_train
        for p in PER_EPISODE
    }
    per_warm_episode = {
        p: sum(s for ph, ep, s in timer.records if ph == p and ep < warm) / warm
        for p in PER_EPISODE
    }
    evals = [s for ph, ep, s in timer.records if ph == "evaluation"]
    evals_scored = [
        s for ph, ep, s in timer.records if ph == "evaluation" and ep > warm
    ]  # with a trained model the CAI variants also score the test states
    plots = [s for ph, _, s in timer.records if ph == "logging"]

    # -- projection to the full run -------------------------------------------------------------
    e_full = args.project_episodes
    project = {}
    for p in PER_EPISODE:
        project[p] = (warm * per_warm_episode[p] + (e_full - warm) * per_train_episode[p]) / e_full
    eval_cost = sum(evals_scored) / len(evals_scored) if evals_scored else sum(evals) / len(evals)
    project["evaluation"] = eval_cost * (e_full // cfg.eval_every) / e_full
    project["logging"] = sum(plots) / len(plots) * (e_full // cfg.eval_every) / e_full
    model = {}
    if train_calls:
        from torchrl_oc.cai import CAISchedule

        schedule = CAISchedule(
            warmup_episodes=cfg.warmup_episodes,
            train_every=cfg.cai_train_every,
            episode_len=cfg.max_episode_steps,
            multiplier=cfg.cai_multiplier,
            multiplier_initial=cfg.cai_multiplier_initial,
        )
        steps = sum(c["steps"] for c in train_calls)
        train_s = sum(c["train_s"] for c in train_calls)
        scored = sum(c["scored_states"] for c in train_calls)
        rescore_s = sum(c["rescore_s"] for c in train_calls)
        ms_per_step = train_s / steps * 1e3
        s_per_state = rescore_s / scored
        full_steps = schedule.total_steps(e_full)
        calls = [e for e in range(e_full) if schedule.at(e)[0]]
        ends_share = max(c["scored_states"] / c["rescored"] for c in train_calls)

        def rescored_states(latest: int, every: int) -> float:
            """States scored by the run's rescorings (latest 0: the whole buffer each call)."""
            return sum(
                min(e + 1, cfg.buffer_episodes, latest if latest and k % every else e + 1)
                * cfg.max_episode_steps
                * ends_share
                for k, e in enumerate(calls)
            )

        full_states = rescored_states(
            getattr(cfg, "cai_rescore_latest_episodes", 0),
            getattr(cfg, "cai_full_rescore_every", 1),
        )
        project["model_train"] = full_steps * ms_per_step / 1e3 / e_full
        project["rescore"] = full_states * s_per_state / e_full
        model = {
            "calls": train_calls,
            "ms_per_step": ms_per_step,
            "rescore_states_per_s": 1.0 / s_per_state,
            "full_run_steps": full_steps,
            "full_run_calls": len(calls),
            "full_run_rescored_states": full_states,
            "per_call_at_steps_10000_s": 10000 * ms_per_step / 1e3,
            "per_call_rescore_150k_s": 150000 * ends_share * s_per_state,
            # arithmetic only (no run checks that such a schedule learns the same)
            "what_if_model_train_s_per_episode": {
                f"multiplier {m}, initial {mi}": dataclasses.replace(
                    schedule, multiplier=m, multiplier_initial=mi
                ).total_steps(e_full)
                * ms_per_step
                / 1e3
                / e_full
                for m, mi in ((2, 8), (1, 4), (0.5, 2), (0.25, 1))
            },
            "what_if_rescore_s_per_episode": {
                f"latest {n} episodes, full every {k}": rescored_states(n, k) * s_per_state / e_full
                for n, k in ((0, 1), (1000, 2), (1000, 4), (500, 4))
            },
        }
    else:
        project["model_train"] = project["rescore"] = 0.0
    if len(checkpoints) >= 2:
        import numpy as np

        x = np.array([c["stored"] for c in checkpoints], dtype=float)
        y = np.array([c["s"] for c in checkpoints])
        b, a = np.polyfit(x, y, 1)
    else:
        a, b = (checkpoints[0]["s"] if checkpoints else 0.0), 0.0
    sizes = [
        min(e, cfg.buffer_episodes) * cfg.max_episode_steps
        for e in range(cfg.checkpoint_every, e_full + 1, cfg.checkpoint_every)
    ]
    project["checkpoint"] = sum(max(0.0, a + b * n) for n in sizes) / e_full
    # once per run: the setup and the held-out episodes of the diagnostics (cached in the logdir)
    project["setup"] = totals["setup"] / e_full
    project["held_out_data"] = totals["held_out_data"] / e_full
    # per training call: the held-out checks, times the full run's calls
    diag = [s for ph, _, s in timer.records if ph == "diagnostics"]
    project["diagnostics"] = (
        sum(diag) / len(diag) * model.get("full_run_calls", 0) / e_full if diag else 0.0
    )
    # the rest of the training loop (tqdm, csv, seeding), per episode of the slice
    project["other"] = totals["other"] / cfg.episodes
    project_total = sum(project.values())
    return {
        "variant": variant,
        "argv": argv,
        "episodes": cfg.episodes,
        "warmup_episodes": warm,
        "wall_s": total,
        "load_before": load_before,
        "load_after": load_after,
        "torch_threads": torch.get_num_threads(),
        "phase_totals_s": dict(totals),
        "per_training_episode_s": per_train_episode,
        "per_training_episode_sum_s": sum(per_train_episode.values()),
        "per_warmup_episode_s": per_warm_episode,
        "evaluation_call_s": evals,
        "plot_call_s": plots,
        "checkpoint_calls": checkpoints,
        "model": model,
        "projected_per_episode_s": project,
        "projected_per_episode_total_s": project_total,
        "projected_episodes": e_full,
        "final_updates": summary["updates"],
    }


def _linear_macs(module) -> tuple[int, int]:
    """Multiply-adds per row of all ``nn.Linear`` layers of ``module``, and of its first one."""
    from torch import nn

    layers = [m for m in module.modules() if isinstance(m, nn.Linear)]
    return sum(m.in_features * m.out_features for m in layers), (
        layers[0].in_features * layers[0].out_features
    )


def compute_floor(example, args) -> dict:
    """The matmul FLOPs of a CAI model step and of a DDPG update, and what they cost here.

    Forward ``2 B sum(in * out)`` FLOPs; backward twice that (weight and input gradients) less the
    first layer's input gradient. DDPG update (actor loss with one actor pass): forwards of the
    target actor, target critic, critic, actor and critic-for-the-actor-loss; backwards of the
    critic (weights and inputs), of the critic for the actor loss (inputs only) and of the actor.
    The throughput is that of ``torch.mm`` at the layer shapes, one thread.
    """
    import torch

    env = example.make_env("FetchPickAndPlace")
    cfg = example.parse_config(["--variant", "all", "--logdir", str(args.logdir / "floor")])
    agent = example.Agent(cfg, env)
    env.close()
    model = agent.cai.loss_module
    m_all, m_first = _linear_macs(model)
    a_all, a_first = _linear_macs(agent.loss.actor_network)
    c_all, c_first = _linear_macs(agent.loss.value_network)
    b_model, b_ddpg = agent.cai.batch_size, cfg.batch_size
    model_flop = 2 * b_model * (3 * m_all - m_first)
    forwards = 2 * a_all + 3 * c_all
    backwards = (2 * c_all - c_first) + (c_all - c_first) + (2 * a_all - a_first)
    ddpg_flop = 2 * b_ddpg * (forwards + backwards)
    x, w = torch.randn(max(b_model, b_ddpg), 256), torch.randn(256, 256)
    for _ in range(10):
        x @ w
    reps = 400
    start = time.perf_counter()
    for _ in range(reps):
        x @ w
    gflops = 2 * x.shape[0] * 256 * 256 * reps / (time.perf_counter() - start) / 1e9
    return {
        "matmul_gflops_1_thread": gflops,
        "model_step_gflop": model_flop / 1e9,
        "model_step_floor_ms": model_flop / gflops / 1e6,
        "ddpg_update_gflop": ddpg_flop / 1e9,
        "ddpg_update_floor_ms": ddpg_flop / gflops / 1e6,
        "updates_per_episode": cfg.updates_per_episode,
    }


def update_anchor(example, args, n: int = 60) -> dict:
    """Our DDPG update (``Agent.update``) against stock torchrl on the same networks and data.

    Stock: ``torchrl.objectives.DDPGLoss`` (no action penalty, no target clipping),
    ``torch.optim.Adam`` with its defaults, ``SoftUpdate`` after each update, batches from the
    same HER buffer: the DDPG+HER loop of the torchrl examples.
    """
    import torch
    from torchrl.envs.utils import RandomPolicy
    from torchrl.objectives import DDPGLoss, SoftUpdate

    env = example.make_env("FetchPickAndPlace")
    cfg = example.parse_config(["--variant", "her", "--logdir", str(args.logdir / "anchor")])
    agent = example.Agent(cfg, env)
    policy = RandomPolicy(env.action_spec)
    env.set_seed(0)
    for _ in range(40):
        agent.store(env.rollout(cfg.max_episode_steps, policy, break_when_any_done=False))
    env.close()
    stock = DDPGLoss(agent.actor, agent.loss.value_network, delay_actor=True, delay_value=True)
    stock.make_value_estimator(gamma=cfg.gamma)
    stock_opt = torch.optim.Adam(stock.parameters(), lr=cfg.lr)
    stock_target = SoftUpdate(stock, eps=cfg.polyak)

    def stock_update():
        out = stock(agent.rb.sample())
        stock_opt.zero_grad(set_to_none=True)
        (out["loss_actor"] + out["loss_value"]).backward()
        stock_opt.step()
        stock_target.step()

    out = {}
    for name, fn in (("ours", lambda: agent.update(1)), ("stock_torchrl", stock_update)):
        for _ in range(5):
            fn()
        start = time.perf_counter()
        for _ in range(n):
            fn()
        out[f"{name}_ms_per_update"] = (time.perf_counter() - start) / n * 1e3
    start = time.perf_counter()
    for _ in range(n):
        agent.rb.sample()
    out["sample_ms"] = (time.perf_counter() - start) / n * 1e3
    return out


def model_curve(example, args) -> dict:
    """Held-out NLL of a fresh CAI model against its gradient steps, on a slice's own buffer.

    Informs the question whether a cheaper model schedule could learn the same model (it does not
    answer it: that needs the RL learning curve). The buffer of the CAI-all run of the slice
    (``--model-curve CHECKPOINT``) holds episodes 0-199 (random warm-up) and 200-319 (policy with
    causal exploration). A fresh model of the example (fp32, spectral variance head) trains as
    :meth:`CAITrainer.train` does (``TransitionModelLoss`` with ``target_scale`` 50, fused Adam
    8e-4, betas (0.9, 0.9), batches of 500 drawn uniformly with replacement) on episodes 0-199,
    as at the schedule's first call (which takes 40,000 steps), and the mean NLL (model in eval
    mode) is read on episodes 0-199 and on the unseen episodes 200-319 along the way.

    With ``--curve-detection-episodes N`` the influence detection of the model is read at the
    same marks: CAI (``CAIScorer``, K = 32 as in the example) on ``N`` random and ``N`` scripted
    pick-and-place FetchPickAndPlace episodes with counterfactual control labels
    (:func:`~torchrl_oc.cai.datasets.make_fetch_detection_data`, seed 1000), AUC / AP against
    the labels, on all of them and on the random ones (the kind of data the model trains on).
    """
    import torch

    from torchrl_oc.cai import CAIScorer
    from torchrl_oc.cai.datasets import make_fetch_detection_data
    from torchrl_oc.cai.evaluation import evaluate_influence_detection
    from torchrl_oc.modules import GaussianTransitionModel
    from torchrl_oc.objectives import TransitionModelLoss
    from torchrl_oc.utils.run_dir import load_checkpoint

    env = example.make_env("FetchPickAndPlace")
    action_spec = env.action_spec
    cfg = example.parse_config(["--variant", "all", "--logdir", str(args.logdir / "curve")])
    agent = example.Agent(cfg, env)
    env.close()
    labelled = None
    if args.curve_detection_episodes:
        n = args.curve_detection_episodes
        labelled = make_fetch_detection_data(
            "FetchPickAndPlace", num_random_episodes=n, num_scripted_episodes=n, seed=1000
        ).reshape(-1)
        labelled["random"] = ~labelled["scripted"].reshape(-1)
    load_checkpoint(args.model_curve, {"replay_buffer": agent.rb})
    torch.manual_seed(0)
    model = GaussianTransitionModel(25, 4, 3, variance_head=cfg.cai_variance_head)
    loss = TransitionModelLoss(model, target_scale=50.0)
    storage = agent.rb.storage
    data = storage[: len(storage)].select(*loss.in_keys)
    split = cfg.warmup_episodes * cfg.max_episode_steps
    train, held_out = data[:split], data[split:]
    opt = torch.optim.Adam(loss.parameters(), lr=8e-4, betas=(0.9, 0.9), fused=True)
    generator = torch.Generator().manual_seed(0)

    def nll(part) -> float:
        loss.eval()
        with torch.no_grad():
            value = float(loss(part)["loss_transition"])
        loss.train()
        return value

    def detection() -> dict:
        loss.eval()
        scorer = CAIScorer(model, action_spec, num_samples=cfg.cai_samples, seed=0)
        with torch.no_grad():
            scored = scorer(labelled.clone())
        loss.train()
        out = {}
        for subset, mask in (("all", None), ("random", "random")):
            m = evaluate_influence_detection(scored, {"cai": "cai_score"}, mask_key=mask)["cai"]
            out[subset] = {"auc": m["auc"], "ap": m["ap"], "positive_rate": m["positive_rate"]}
        return out

    marks = sorted(
        {m for m in (625, 1250, 2500, 5000, 10000, 20000, 40000) if m <= args.curve_steps}
    )
    curve = []
    loss.train()
    start = time.perf_counter()
    for step in range(1, args.curve_steps + 1):
        batch = train[torch.randint(split, (agent.cai.batch_size,), generator=generator)]
        value = loss(batch)["loss_transition"]
        opt.zero_grad(set_to_none=True)
        value.backward()
        opt.step()
        if step in marks:
            curve.append({"steps": step, "train_nll": nll(train), "held_out_nll": nll(held_out)})
            if labelled is not None:
                curve[-1]["detection"] = detection()
            print(curve[-1], flush=True)
    return {
        "checkpoint": str(args.model_curve),
        "train_transitions": split,
        "held_out_transitions": len(held_out),
        "schedule_first_call_steps": agent.cai.schedule.at(cfg.warmup_episodes - 1)[1],
        "detection_episodes": {
            "random": args.curve_detection_episodes,
            "scripted": args.curve_detection_episodes,
            "seed": 1000,
        },
        "curve": curve,
        "wall_s": time.perf_counter() - start,
    }


def run_here(args) -> dict:
    import torch

    torch.set_num_threads(1)
    example = load_example(args.code_root)
    import torchrl_oc

    out = {
        "_code": {"torchrl_oc": str(Path(torchrl_oc.__file__).parent), "root": str(args.code_root)},
        "_floor": compute_floor(example, args),
        "_update_anchor": update_anchor(example, args),
    }
    print(f"[{args.label}] {out['_floor']} {out['_update_anchor']}", flush=True)
    for variant in args.variants:
        logdir = args.logdir / args.label / variant
        shutil.rmtree(logdir, ignore_errors=True)  # this script's own run folder
        out[variant] = measure_variant(example, variant, args, logdir)
        r = out[variant]
        print(
            f"[{args.label}] {variant}: {r['projected_per_episode_total_s']:.3f} s/episode "
            f"projected ({r['per_training_episode_sum_s']:.3f} s per training episode in the "
            f"per-episode phases); wall {r['wall_s']:.0f} s, load {r['load_before'][0]:.2f}",
            flush=True,
        )
    return out


def git(*argv: str) -> str:
    return subprocess.run(
        ["git", "-C", str(ROOT), *argv], check=True, capture_output=True, text=True
    ).stdout.strip()


def summarise(runs: dict) -> dict:
    out = {}
    for label, variants in runs.items():
        variants = {v: r for v, r in variants.items() if not v.startswith("_")}
        row = {v: r["projected_per_episode_total_s"] for v, r in variants.items()}
        if "her" in row and "all" in row:
            row["all_over_her"] = row["all"] / row["her"]
            steady = {v: variants[v]["per_training_episode_sum_s"] for v in ("her", "all")}
            row["training_episode_phases_all_over_her"] = steady["all"] / steady["her"]
        out[label] = row
    return out


def measure_revision(args, rev: str) -> dict:
    """Run this script on a git worktree of ``rev`` in a subprocess (its library and example)."""
    with tempfile.TemporaryDirectory(prefix="cai_cost_") as tmp:
        tree = Path(tmp) / "tree"
        git("worktree", "add", "--detach", str(tree), rev)
        try:
            raw = Path(tmp) / "baseline.json"
            cmd = [
                sys.executable,
                str(Path(__file__).resolve()),
                "--code-root",
                str(tree),
                "--label",
                "baseline",
                "--raw-output",
                str(raw),
                "--logdir",
                str(args.logdir),
                "--episodes",
                str(args.episodes),
                "--project-episodes",
                str(args.project_episodes),
                "--train-steps-cap",
                str(args.train_steps_cap),
                "--variants",
                *args.variants,
            ]
            if args.profile_dir:
                cmd += ["--profile-dir", str(args.profile_dir / "baseline")]
            if args.extra:
                cmd += ["--extra", *args.extra]
            env = {**os.environ, "PYTHONPATH": str(tree)}
            subprocess.run(cmd, check=True, env=env)
            return json.loads(raw.read_text())
        finally:
            git("worktree", "remove", "--force", str(tree))


def mean_over_rounds(rounds: list[dict]) -> dict:
    """Per revision and variant: projected s/episode by phase and in total, mean over rounds."""
    out: dict = {"rounds": len(rounds)}
    labels = list(dict.fromkeys(label for r in rounds for label in r["runs"]))
    for label in labels:
        per = [r["runs"][label] for r in rounds if label in r["runs"]]
        row: dict = {}
        for variant in per[0]:
            if variant.startswith("_"):
                continue
            results = [p[variant] for p in per]
            phases = results[0]["projected_per_episode_s"]
            row[variant] = {
                "total": sum(x["projected_per_episode_total_s"] for x in results) / len(results),
                "by_round": [x["projected_per_episode_total_s"] for x in results],
                "phases": {
                    ph: sum(x["projected_per_episode_s"][ph] for x in results) / len(results)
                    for ph in phases
                },
            }
        if "her" in row and "all" in row:
            row["all_over_her"] = row["all"]["total"] / row["her"]["total"]
        out[label] = row
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variants", nargs="+", default=["her", "all"])
    parser.add_argument("--episodes", type=int, default=320)
    parser.add_argument("--project-episodes", type=int, default=3000)
    parser.add_argument(
        "--train-steps-cap",
        type=int,
        default=2000,
        help="gradient steps timed per model-training call (0: all the schedule's)",
    )
    parser.add_argument(
        "--baseline-ref", default=None, help="also measure this git revision first (worktree)"
    )
    parser.add_argument("--code-root", type=Path, default=ROOT, help=argparse.SUPPRESS)
    parser.add_argument("--label", default="current")
    parser.add_argument(
        "--logdir", type=Path, default=Path.home() / "torchrl_oc_runs" / "cai_speed"
    )
    parser.add_argument("--profile-dir", type=Path, default=None, help="write cProfile stats")
    parser.add_argument("--output", type=Path, default=OUT)
    parser.add_argument("--raw-output", type=Path, default=None, help=argparse.SUPPRESS)
    parser.add_argument(
        "--extra", nargs=argparse.REMAINDER, default=[], help="more example options (last)"
    )
    parser.add_argument(
        "--model-curve",
        type=Path,
        default=None,
        help="only add the held-out NLL curve of a fresh model on this checkpoint's buffer",
    )
    parser.add_argument("--curve-steps", type=int, default=20000)
    parser.add_argument(
        "--curve-detection-episodes",
        type=int,
        default=0,
        help="with --model-curve: also read CAI detection on this many random and scripted "
        "labelled episodes at each mark",
    )
    parser.add_argument(
        "--current-first", action="store_true", help="measure this tree before the baseline"
    )
    parser.add_argument(
        "--previous", type=Path, default=None, help="a result file whose rounds to keep"
    )
    args = parser.parse_args()
    command = "python " + " ".join([os.path.relpath(__file__, ROOT), *sys.argv[1:]])

    if args.model_curve is not None:  # added to the existing result file
        import torch

        torch.set_num_threads(1)
        result = json.loads(args.output.read_text()) if args.output.exists() else {}
        from torchrl_oc.utils.host import host_info

        curve = model_curve(load_example(ROOT), args)
        result["model_curve"] = {"command": command, "host": host_info(), **curve}
        args.output.write_text(json.dumps(result, indent=1) + "\n")
        return

    if args.raw_output is not None:  # a subprocess measuring one revision
        args.raw_output.write_text(json.dumps(run_here(args), indent=1))
        return

    runs: dict = {}
    revisions = {}
    order = ["current", "baseline"] if args.current_first else ["baseline", "current"]
    for label in order:
        if label == "baseline" and args.baseline_ref:
            revisions["baseline"] = git("rev-parse", args.baseline_ref)
            runs["baseline"] = measure_revision(args, revisions["baseline"])
        elif label == "current":
            if args.profile_dir:
                args.profile_dir = args.profile_dir / args.label
            runs[args.label] = run_here(args)
            dirty = bool(
                git("status", "--porcelain", "--", "torchrl_oc", "examples", "benchmarks/*.py")
            )
            revisions[args.label] = git("rev-parse", "HEAD") + (
                " + uncommitted changes" if dirty else ""
            )
    date = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%S%z")
    rounds = []
    if args.previous is not None:  # earlier rounds of the same comparison, e.g. in the other order
        prev = json.loads(args.previous.read_text())
        rounds = prev.get("rounds") or [
            {
                "command": prev["command"],
                "date": prev["date"],
                "order": list(prev["runs"]),
                "revisions": prev["revisions"],
                "summary": prev["summary_projected_s_per_episode"],
                "runs": prev["runs"],
            }
        ]
    rounds.append(
        {
            "command": command,
            "date": date,
            "order": [args.label if label == "current" else label for label in order],
            "revisions": revisions,
            "summary": summarise(runs),
            "runs": runs,
        }
    )

    import torch

    from torchrl_oc.utils.host import host_info

    result = {
        "command": command,
        "host": host_info(),
        "date": date,
        "machine": {
            "platform": platform.platform(),
            "cpu_count": os.cpu_count(),
            "torch": torch.__version__,
            "python": platform.python_version(),
        },
        "torch_threads": 1,
        "release_config": RELEASE,
        "extra_options": args.extra,
        "episodes_measured": args.episodes,
        "method": (
            "main() of examples/cai_ddpg_her.py run for the measured episodes with the phases "
            "timed by wrapping the functions doing them (exclusive times); per-episode phases "
            "are means over the training episodes after the warm-up; model training and "
            "rescoring are timed per gradient step / per scored state in the slice's training "
            "calls (buffer of 10,000 and 15,000 transitions) and amortised over the schedule "
            "of a projected_episodes run; see the module docstring. Each round measures both "
            "revisions one after the other; the mean is over rounds"
        ),
        "summary_projected_s_per_episode": mean_over_rounds(rounds),
        "rounds": rounds,
    }
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result["summary_projected_s_per_episode"], indent=1))


if __name__ == "__main__":
    main()
