"""Env frames/s of the two flagship policies under the local, multi and ray collectors.

Measures, on this machine, with 1 and 2 workers (``torchrl_oc.collectors.make_collector``):

* the CAI-all exploration policy of ``examples/cai_ddpg_her.py`` on FetchPickAndPlace (3 x 256
  actor, and on 30 % of the steps the CAI-argmax over 32 candidate actions of the 4 x 256 CAI
  model: CAI-act's exploration cost is inside the collection),
* the SMORL goal-attention SAC policy on 3-object ``MultiObjectRearrange`` with ground-truth
  slots (``torchrl_oc.smorl``: the config defaults, imagined goals and the matching reward),

each over whole training episodes (``reset_at_each_iter``, one episode per worker per batch):
the collector's start-up (processes / Ray actors), then frames/s over ``--batches`` batches
after one warm-up batch, and the learner-side weight update (``update_policy_weights_``; for
``ray`` with and without the CAI model, which is sent only when its version moved). Ray's own
start-up is the local cluster's ``ray.init``.

From the measured phase costs of a CAI training episode
(``benchmarks/results/cai_rl_episode_cost*.json``), it then sizes what N collection workers
(e.g. on N nodes of a cluster) would change: collection (with the CAI candidates) is divided by
N, plus the measured Ray per-batch overhead amortised over the N episodes of a batch, while the
DDPG updates, CAI model training, rescoring and evaluation stay serial on the learner.

    python benchmarks/collector_scaling.py            # ~5 minutes on 2 cores

Writes ``benchmarks/results/collector_scaling.json`` with ``host_info()`` (its 1-minute load
says how contended the cores were).
"""

from __future__ import annotations

import argparse
import datetime
import functools
import json
import math
import statistics
import sys
import time
from pathlib import Path

import torch
from tensordict.nn import TensorDictModule

from torchrl_oc.cai import CAIScorer, CausalActionExploration
from torchrl_oc.collectors import init_ray, make_collector, require_ray
from torchrl_oc.envs import make_env
from torchrl_oc.modules import GaussianTransitionModel, GoalConditionedMLP, RunningNormalizer
from torchrl_oc.smorl import SMORLAgent, parse_config, pretrain_data, train_env_factory
from torchrl_oc.smorl.config import episode_steps
from torchrl_oc.utils.host import host_info

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "collector_scaling.json"
COST_FILES = sorted((ROOT / "benchmarks" / "results").glob("cai_rl_episode_cost*.json"))
FETCH_ENV, FETCH_STEPS = "FetchPickAndPlace", 50
# phases of a training episode that N collection workers run in parallel; the rest stays serial
PARALLEL_PHASES = ("collection", "cai_candidates")
PROJECTED_WORKERS = (1, 2, 4, 8, 16, 32, 64)


class CAIAll:
    """The CAI-all exploration policy of examples/cai_ddpg_her.py (defaults), for collection."""

    def __init__(self) -> None:
        env = make_env(FETCH_ENV)
        spec = env.observation_spec
        obs_dim, goal_dim = spec["observation"].shape[-1], spec["desired_goal"].shape[-1]
        act_dim = env.action_spec.shape[-1]
        obs_norm, goal_norm = RunningNormalizer(obs_dim), RunningNormalizer(goal_dim)
        actor = TensorDictModule(
            GoalConditionedMLP(obs_norm, goal_norm, act_dim, tanh_output=True),
            in_keys=["observation", "desired_goal"],
            out_keys=["action"],
        )
        self.model = GaussianTransitionModel(obs_dim, act_dim, goal_dim, variance_head="spectral")
        scorer = CAIScorer(self.model, env.action_spec, num_samples=32, write_candidates=True)
        self.policy = CausalActionExploration(
            actor, env.action_spec, scorer=scorer, eps=0.3, fraction_active=1.0, noise_std=0.2
        )
        self.version = 0
        env.close()
        self.env_fn = functools.partial(make_env, FETCH_ENV)
        self.steps = FETCH_STEPS


class SMORLGT:
    """The SMORL attention policy on ground-truth slots, 3 objects (torchrl_oc.smorl defaults)."""

    def __init__(self) -> None:
        # --num-workers 2: the goal sampler draws from the global RNG (no torch.Generator in the
        # env constructor), so the same constructor serves every collector kind
        cfg = parse_config(["--n-objects", "3", "--num-workers", "2", "--pretrain-steps", "400"])
        agent = SMORLAgent(cfg, pretrain_data(cfg))
        self.policy, self.model, self.version = agent.actor, None, 0
        self.env_fn = train_env_factory(cfg, agent)
        self.steps = episode_steps(cfg)


def measure(kind: str, workers: int, setup, batches: int) -> dict:
    batches = math.ceil(batches * FETCH_STEPS / setup.steps)  # the same frames for both policies
    t0 = time.perf_counter()
    versioned = {setup.model: lambda: setup.version} if setup.model is not None else None
    collector = make_collector(
        kind, setup.env_fn, setup.policy, frames_per_batch=setup.steps * workers,
        total_frames=-1, num_workers=workers, versioned=versioned, reset_at_each_iter=True,
        auto_register_policy_transforms=False,
    )  # fmt: skip
    collector.set_seed(0)
    if kind != "local":
        collector.update_policy_weights_()
    startup = time.perf_counter() - t0
    it = iter(collector)
    next(it)  # warm-up
    times, frames = [], 0
    for _ in range(batches):
        t = time.perf_counter()
        batch = next(it)
        times.append(time.perf_counter() - t)
        frames += batch.numel()
    row = {
        "kind": kind,
        "workers": workers,
        "startup_s": startup,
        "batch_s_median": statistics.median(times),
        "frames": frames,
        "frames_per_s": frames / sum(times),
    }
    if kind != "local":
        sync = []
        for _ in range(3):
            t = time.perf_counter()
            collector.update_policy_weights_()
            sync.append(time.perf_counter() - t)
        row["weight_update_s"] = statistics.median(sync)
        if kind == "ray":
            row["weight_update_bytes"] = collector.last_update["bytes"]
            ray, worker = require_ray(), collector.remote_collectors[0]
            calls = []
            for _ in range(5):  # a remote call's round trip, without collection
                t = time.perf_counter()
                ray.get(worker.get_distant_attr.remote("frames_per_batch"))
                calls.append(time.perf_counter() - t)
            row["remote_call_s"] = statistics.median(calls)
            row["batch_bytes"] = batch.bytes()  # what crosses the network per batch on a cluster
            if setup.model is not None:
                setup.version += 1  # as after a CAI model training call
                t = time.perf_counter()
                collector.update_policy_weights_()
                row["weight_update_with_cai_model_s"] = time.perf_counter() - t
                row["weight_update_with_cai_model_bytes"] = collector.last_update["bytes"]
    collector.shutdown()
    return row


def projection(rows: dict, ray_overhead_s: float) -> list[dict]:
    """s per training episode with N collection workers, from each cost file's CAI phases."""
    out = []
    for path in COST_FILES:
        data = json.loads(path.read_text())
        summary = data["summary_projected_s_per_episode"]
        rev = "current" if "current" in summary else "baseline"
        for variant, entry in summary[rev].items():
            if not isinstance(entry, dict) or "phases" not in entry:
                continue
            phases = entry["phases"]
            parallel = sum(phases.get(p, 0.0) for p in PARALLEL_PHASES)
            serial = sum(v for k, v in phases.items() if k not in PARALLEL_PHASES)
            by_n = {
                str(n): serial + parallel / n + (ray_overhead_s / n if n > 1 else 0.0)
                for n in PROJECTED_WORKERS
            }
            out.append({
                "file": str(path.relative_to(ROOT)),
                "options": data.get("extra_options", []),
                "variant": variant,
                "s_per_episode_measured": entry["total"],
                "parallel_s": parallel,
                "serial_s": serial,
                "serial_share": serial / (serial + parallel),
                "s_per_episode_with_n_workers": by_n,
                "max_speedup": (serial + parallel) / serial,
                "run_h_3000_episodes": entry["total"] * 3000 / 3600,
            })  # fmt: skip
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--batches", type=int, default=4, help="timed batches of 50-step episodes per setting"
    )
    parser.add_argument("--output", type=Path, default=OUT)
    args = parser.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    host_before = host_info()
    t = time.perf_counter()
    init_ray(2)
    ray_init_s = time.perf_counter() - t
    results = {}
    for name, setup in (("cai_all", CAIAll()), ("smorl_gt", SMORLGT())):
        rows = []
        for kind in ("local", "multi", "ray"):
            for workers in (1, 2):
                rows.append(measure(kind, workers, setup, args.batches))
                print(name, rows[-1], flush=True)
        results[name] = rows
    cai = {(r["kind"], r["workers"]): r for r in results["cai_all"]}
    # what going through Ray adds to each batch of a training loop: the remote call's round trip
    # and the actor's weight update after each learner update (the CAI model goes only after a
    # training call, every 100 episodes); the batch time difference against local is reported
    # too, but on shared cores it mostly measures the contention
    ray_overhead = cai["ray", 2]["remote_call_s"] + cai["ray", 2]["weight_update_s"]
    batch_diff = cai["ray", 1]["batch_s_median"] - cai["local", 1]["batch_s_median"]
    out = {
        "command": "python benchmarks/collector_scaling.py " + " ".join(sys.argv[1:]),
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "host": host_info(),
        "host_at_start": host_before,
        "contended": (
            "measured while two long training runs (and other jobs) used the machine's 2 cores: "
            "host.load_1min says how busy; absolute frames/s are lower than on an idle host and "
            "2 workers cannot beat 1 by much on 2 shared cores"
        ),
        "ray_init_s": ray_init_s,
        "settings": {
            "fetch_env": FETCH_ENV,
            "smorl": "3 objects, gt slots, config defaults",
            "batches": args.batches,
            "torch_threads": 1,
        },  # fmt: skip
        "results": results,
        "ray_per_batch_overhead_s": ray_overhead,
        "ray_minus_local_batch_s_1_worker": batch_diff,
        "cluster_projection": {
            "method": (
                "s per training episode = serial + parallel / N + ray_per_batch_overhead_s / N, "
                f"with parallel = {' + '.join(PARALLEL_PHASES)} of the measured phase costs "
                "(one episode per worker per batch, all N in parallel) and serial = every other "
                "phase (DDPG updates, CAI model training, rescoring, evaluation on the learner)"
            ),
            "rows": projection(results, ray_overhead),
        },
        "sweep_projection": (
            "a seed sweep (python -m torchrl_oc.sweep) runs its trials concurrently, 1 CPU each "
            "(plus its workers under --collector multi): with S seeds and at least S free CPUs "
            "on the cluster it takes about one run's time (run_h_3000_episodes above) instead "
            "of S of them in sequence; this is where a cluster of N nodes pays off for these "
            "examples, since a single run's learner stays serial"
        ),
    }
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
