"""How fast does CAIScorer score states on this CPU, and how much memory does it need?

Measures, for the reference RL model (GaussianTransitionModel 25 + 4 -> 4 x 256 tanh -> 3,
batch-norm input) and K = 32 candidate actions:

1. scored states/s for float32 and bfloat16 autocast, over a sweep of chunk sizes and with 1
   and with all intra-op threads (other jobs share this machine's 2 cores: the load average is
   recorded next to every figure);
2. peak resident memory added by scoring 100k states (``ru_maxrss`` delta in a fresh
   subprocess per configuration);
3. the bf16 score error against float32 on the same states and the same candidate actions;
4. for reference, a plain float32 forward of the MLP alone on 32 x states (``model.mlp``).

The model is first trained briefly on synthetic transitions (the action moves the object only
when ``obs[0] > 0``) so that scores span a realistic range (0 to ~log K).

Run::

    .venv/bin/python benchmarks/cai_scoring_speed.py

writes ``benchmarks/results/cai_scoring_speed.json`` (``--quick`` for a smoke run).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

import torch
from torch import nn
from torchrl.data import Bounded

import torchrl_oc
from torchrl_oc.cai.scorer import CAIScorer
from torchrl_oc.modules.transition_model import GaussianTransitionModel
from torchrl_oc.utils.host import host_info

OBS_DIM, ACT_DIM, TARGET_DIM = 25, 4, 3
ACTION_SPEC = Bounded(-1.0, 1.0, shape=(ACT_DIM,))
DTYPES = {"fp32": None, "bf16": torch.bfloat16}


def make_model(train_steps: int, seed: int = 0) -> GaussianTransitionModel:
    """Reference RL model, trained briefly on synthetic partly-controllable transitions.

    The object moves with the action (``2 * a[:3]``) only when ``obs[0] > 0``. Trained with one
    intra-op thread: on this shared 2-core machine two threads made each step ~50x slower.
    """
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    torch.manual_seed(seed)
    model = GaussianTransitionModel(OBS_DIM, ACT_DIM, TARGET_DIM)  # 4 x 256 tanh, batch-norm
    opt = torch.optim.Adam(model.parameters(), lr=1e-3, betas=(0.9, 0.9))
    for _ in range(train_steps):
        obs, act = sample_states(500), torch.rand(500, ACT_DIM) * 2 - 1
        control = (obs[:, :1] > 0).float()
        target = control * act[:, :TARGET_DIM] * 2 + 0.05 * torch.randn(500, TARGET_DIM)
        loc, scale = model.loc_scale(obs, act)
        loss = nn.functional.gaussian_nll_loss(loc, target, scale.square(), full=True)
        opt.zero_grad()
        loss.backward()
        opt.step()
    torch.set_num_threads(threads)
    return model.eval()


def sample_states(n: int, seed: int | None = None) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed) if seed is not None else None
    return torch.randn(n, OBS_DIM, generator=g)


def timed(fn, repeats: int) -> list[float]:
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def load() -> float:
    return round(os.getloadavg()[0], 2)


def sweep(model, obs, args) -> list[dict]:
    rows = []
    for threads in args.threads:
        torch.set_num_threads(threads)
        for dtype_name, dtype in DTYPES.items():
            for chunk in args.chunks:
                scorer = CAIScorer(
                    model,
                    ACTION_SPEC,
                    num_samples=args.num_samples,
                    chunk_size=chunk,
                    autocast_dtype=dtype,
                    seed=0,
                )
                scorer.score(obs[: min(len(obs), 2 * chunk)])  # warm-up
                load_before = load()
                times = timed(lambda s=scorer: s.score(obs), args.repeats)
                rows.append(
                    {
                        "threads": threads,
                        "dtype": dtype_name,
                        "chunk_size": chunk,
                        "states": len(obs),
                        "best_states_per_s": round(len(obs) / min(times), 1),
                        "median_states_per_s": round(len(obs) / sorted(times)[len(times) // 2], 1),
                        "load_avg_1min": load_before,
                    }
                )
                print(json.dumps(rows[-1]), flush=True)
    torch.set_num_threads(args.threads[-1])
    return rows


def mlp_reference(model, args) -> list[dict]:
    """Plain forward of model.mlp (float32, no_grad, standard nn.Sequential) on 32 x states."""
    rows = []
    for threads in args.threads:
        torch.set_num_threads(threads)
        for chunk in args.chunks:
            x = torch.randn(chunk * args.num_samples, OBS_DIM + ACT_DIM)
            n_calls = max(1, args.states_sweep // chunk)
            with torch.no_grad():
                model.mlp(x)
                times = timed(lambda x=x, n=n_calls: [model.mlp(x) for _ in range(n)], args.repeats)
            rows.append(
                {
                    "threads": threads,
                    "chunk_size": chunk,
                    "rows_per_state": args.num_samples,
                    "best_states_per_s": round(n_calls * chunk / min(times), 1),
                    "load_avg_1min": load(),
                }
            )
            print(json.dumps(rows[-1]), flush=True)
    torch.set_num_threads(args.threads[-1])
    return rows


def memory_probe(args) -> None:
    """Child process: ru_maxrss before/after scoring args.states states (one configuration)."""
    torch.set_num_threads(args.probe_threads)
    model = GaussianTransitionModel(OBS_DIM, ACT_DIM, TARGET_DIM).eval()
    obs = sample_states(args.states, seed=1)
    scorer = CAIScorer(
        model,
        ACTION_SPEC,
        num_samples=args.num_samples,
        chunk_size=args.probe_chunk,
        autocast_dtype=DTYPES[args.probe_dtype],
        seed=0,
    )
    scorer.score(obs[:8])  # load kernels before the baseline
    reset = reset_peak_rss()
    before_rss, before_peak = rss_kib()
    t0 = time.perf_counter()
    scorer.score(obs)
    seconds = time.perf_counter() - t0
    _, after_peak = rss_kib()
    print(
        json.dumps(
            {
                "dtype": args.probe_dtype,
                "chunk_size": args.probe_chunk,
                "threads": args.probe_threads,
                "states": args.states,
                "method": "VmHWM - VmRSS, peak reset via /proc/self/clear_refs"
                if reset
                else "ru_maxrss delta (peak not resettable: a lower bound)",
                "rss_before_mib": round(before_rss / 1024, 1),
                "peak_rss_during_mib": round(after_peak / 1024, 1),
                "peak_increase_mib": round(
                    (after_peak - (before_rss if reset else before_peak)) / 1024, 1
                ),
                "input_mib": round(obs.numel() * 4 / 2**20, 1),
                "seconds": round(seconds, 2),
                "states_per_s": round(args.states / seconds, 1),
            }
        )
    )


def rss_kib() -> tuple[int, int]:
    """(current, peak) resident set size in KiB, from /proc (ru_maxrss as a fallback)."""
    try:
        fields = {}
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(("VmRSS", "VmHWM")):
                    key, value = line.split(":")
                    fields[key] = int(value.split()[0])
        return fields["VmRSS"], fields["VmHWM"]
    except (OSError, KeyError):
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        return peak, peak


def reset_peak_rss() -> bool:
    """Reset the kernel's peak-RSS mark to the current RSS (Linux >= 4.0)."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def memory(args, configs) -> list[dict]:
    rows = []
    for dtype_name, chunk, threads in configs:
        cmd = [
            sys.executable,
            __file__,
            "--memory-probe",
            "--states",
            str(args.states),
            "--num-samples",
            str(args.num_samples),
            "--probe-dtype",
            dtype_name,
            "--probe-chunk",
            str(chunk),
            "--probe-threads",
            str(threads),
        ]
        out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
        rows.append({**json.loads(out.strip().splitlines()[-1]), "load_avg_1min": load()})
        print(json.dumps(rows[-1]), flush=True)
    return rows


def bf16_error(model, obs, args, chunk) -> dict:
    scores = {}
    for name, dtype in DTYPES.items():
        scorer = CAIScorer(
            model,
            ACTION_SPEC,
            num_samples=args.num_samples,
            chunk_size=chunk,
            autocast_dtype=dtype,
            seed=0,
        )
        scores[name] = scorer.score(obs)["cai_score"].squeeze(-1).double()
    ref, low = scores["fp32"], scores["bf16"]
    err = (low - ref).abs()
    big = ref.abs() >= 0.1
    rel = err[big] / ref[big].abs()
    corr = torch.corrcoef(torch.stack([ref, low]))[0, 1]
    return {
        "states": len(obs),
        "fp32_score_min": round(ref.min().item(), 4),
        "fp32_score_mean": round(ref.mean().item(), 4),
        "fp32_score_max": round(ref.max().item(), 4),
        "max_abs_error": float(f"{err.max().item():.3g}"),
        "mean_abs_error": float(f"{err.mean().item():.3g}"),
        "p99_abs_error": float(f"{err.quantile(0.99).item():.3g}"),
        "max_rel_error_where_fp32_score_ge_0.1": float(f"{rel.max().item():.3g}"),
        "mean_rel_error_where_fp32_score_ge_0.1": float(f"{rel.mean().item():.3g}"),
        "states_with_fp32_score_ge_0.1": int(big.sum()),
        "pearson_r": round(corr.item(), 6),
    }


def previous_runs(path: Path, keep: int = 4) -> list[dict]:
    """Summaries of the earlier runs in the result file (timings vary with the shared load)."""
    try:
        old = json.loads(path.read_text())
    except (OSError, ValueError):
        return []
    summary = {
        "started": old.get("started"),
        "load_avg_1min_start": old.get("machine", {}).get("load_avg_1min_start"),
        "best": old.get("best"),
        "bf16_max_abs_error": old.get("bf16_vs_fp32", {}).get("max_abs_error"),
        "peak_increase_mib_100k": [
            m.get("peak_increase_mib") for m in old.get("memory_100k_states", [])
        ],
    }
    return ([summary] + old.get("previous_runs", []))[:keep]


def cpu_name() -> str:
    try:
        for line in subprocess.run(["lscpu"], capture_output=True, text=True).stdout.splitlines():
            if line.startswith("Model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--states", type=int, default=100_000, help="states for memory/error")
    parser.add_argument("--states-sweep", type=int, default=8192, help="states per timing")
    parser.add_argument("--num-samples", type=int, default=32)
    parser.add_argument("--chunks", type=int, nargs="+", default=[64, 128, 256, 512, 1024])
    parser.add_argument("--threads", type=int, nargs="+", default=[1, torch.get_num_threads()])
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--train-steps", type=int, default=1000)
    parser.add_argument("--quick", action="store_true", help="smoke run, no result file")
    parser.add_argument("--out", default="benchmarks/results/cai_scoring_speed.json")
    parser.add_argument("--memory-probe", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--probe-dtype", default="fp32", help=argparse.SUPPRESS)
    parser.add_argument("--probe-chunk", type=int, default=256, help=argparse.SUPPRESS)
    parser.add_argument("--probe-threads", type=int, default=1, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.memory_probe:
        memory_probe(args)
        return
    if args.quick:
        args.states, args.states_sweep, args.chunks = 2048, 1024, [256]
        args.repeats, args.train_steps = 1, 5
    args.threads = sorted(set(args.threads))

    started = time.strftime("%Y-%m-%d %H:%M:%S")
    load_start = load()
    model = make_model(args.train_steps)
    obs = sample_states(args.states, seed=1)
    speed = sweep(model, obs[: args.states_sweep], args)
    mlp = mlp_reference(model, args)
    best = {
        name: max((r for r in speed if r["dtype"] == name), key=lambda r: r["best_states_per_s"])
        for name in DTYPES
    }
    # one thread for the 100k-state runs: robust to the 2-thread stalls on a shared machine
    mem = memory(args, [(name, best[name]["chunk_size"], 1) for name in DTYPES])
    torch.set_num_threads(1)
    error = bf16_error(model, obs, args, best["bf16"]["chunk_size"])
    result = {
        "command": "python " + " ".join(sys.argv),
        "started": started,
        "machine": {
            "cpu": cpu_name(),
            "cores_visible": os.cpu_count(),
            "default_torch_threads": max(args.threads),
            "load_avg_1min_start": load_start,
            "load_avg_1min_end": load(),
            "note": (
                "cores shared with other jobs; see load_avg_1min per row. With another process "
                "busy on one core, 2 intra-op threads can stall (median << best in 'throughput')"
            ),
        },
        "host": host_info(),
        "versions": {"torch": torch.__version__, "torchrl_oc": torchrl_oc.__version__},
        "setup": {
            "model": "GaussianTransitionModel(25, 4, 3): 4 x 256 tanh, batch-norm input (eval)",
            "num_samples_K": args.num_samples,
            "kl": "average of variational and product approximations (kl_chunk_size 256)",
            "train_steps_synthetic": args.train_steps,
        },
        "goal_states_per_s": 12_000,
        "best": {
            name: {k: best[name][k] for k in ("threads", "chunk_size", "best_states_per_s")}
            for name in DTYPES
        },
        "throughput": speed,
        "mlp_only_fp32_reference": mlp,
        "memory_100k_states": mem,
        "bf16_vs_fp32": error,
    }
    print(json.dumps({"best": result["best"], "bf16_vs_fp32": error}, indent=1))
    if not args.quick:
        result["previous_runs"] = previous_runs(Path(args.out))
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
