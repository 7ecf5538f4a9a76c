"""Where the CAI model's training step and scoring spend their time, against this core's matmul rate.

CAI-all's extra cost per episode over HER is model training and buffer rescoring
(``benchmarks/cai_rl_episode_cost.py``). This script asks whether either can be made cheaper by
kernels, or only by doing fewer of them: it profiles, on one torch thread,

- ``CAITrainer.train`` steps of the RL transition model (``GaussianTransitionModel`` with the
  spectral variance head, 4 x 256, batch 500; Seitzer, Schölkopf & Martius 2021,
  https://arxiv.org/abs/2106.03443, the authors' release), and
- ``CAIScorer.score`` on a buffer of states (32 candidate actions per state),

counting their FLOPs with ``torch.utils.flop_counter.FlopCounterMode`` and timing them plainly.
The rate of each phase (its FLOPs over its whole wall time) is compared with plain ``torch.mm``
on the phase's main shape, timed in the same process (``peak``). ``torch.profiler`` then gives
the share of op self time per group: matrix multiplies (``aten::mm`` / ``addmm`` / ``bmm``),
activations, the optimiser, indexing and copies, and the rest. A phase that runs at close to the
peak can only get cheaper by doing fewer steps or states.

Writes ``benchmarks/results/cai_compute_bound.json`` with the host::

    python benchmarks/cai_compute_bound.py
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import torch
from tensordict import TensorDict
from torch.profiler import ProfilerActivity, profile
from torch.utils.flop_counter import FlopCounterMode
from torchrl.data import Bounded, LazyTensorStorage, ReplayBuffer

from torchrl_oc.cai import CAIScorer, CAITrainer
from torchrl_oc.modules import GaussianTransitionModel
from torchrl_oc.objectives import TransitionModelLoss
from torchrl_oc.utils.host import host_info

OUT = Path(__file__).resolve().parent / "results" / "cai_compute_bound.json"
OBS, ACT, GOAL = 25, 4, 3  # FetchPickAndPlace: observation, action, achieved goal
GROUPS = {
    "matmul": ("aten::mm", "aten::addmm", "aten::bmm", "aten::matmul", "aten::linear"),
    "activation": ("sigmoid", "tanh", "softplus", "relu"),
    "optimizer": ("adam", "optimizer", "zero_grad", "foreach"),
    "index_copy": ("aten::index", "aten::copy_", "aten::_to_copy", "aten::cat", "aten::stack"),
}


def group_of(name: str) -> str:
    low = name.lower()
    if name in GROUPS["matmul"]:
        return "matmul"
    for group in ("activation", "optimizer", "index_copy"):
        if any(tag in low for tag in GROUPS[group]):
            return group
    return "other"


def profiled_shares(fn) -> dict[str, float]:
    """Share of the op self time per group under ``torch.profiler`` for one call of ``fn``."""
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        fn()
    by_group: dict[str, float] = {}
    for event in prof.key_averages():
        group = group_of(event.key)
        by_group[group] = by_group.get(group, 0.0) + event.self_cpu_time_total
    total = sum(by_group.values())
    return {k: v / total for k, v in sorted(by_group.items(), key=lambda kv: -kv[1])}


def counted_flops(fn) -> int:
    """FLOPs of one call of ``fn`` (``torch.utils.flop_counter``: matmuls and convolutions)."""
    with FlopCounterMode(display=False) as counter:
        fn()
    return counter.get_total_flops()


def timed_s(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def peak_gflop_per_s(m: int, k: int, n: int, repeats: int) -> float:
    """Median rate of ``torch.mm`` of ``[m, k] @ [k, n]`` (GFLOP/s) after a warm-up."""
    a, b = torch.randn(m, k), torch.randn(k, n)
    out = torch.empty(m, n)
    torch.mm(a, b, out=out)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        torch.mm(a, b, out=out)
        times.append(time.perf_counter() - start)
    return 2 * m * k * n / statistics.median(times) / 1e9


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--train-steps", type=int, default=200, help="profiled model steps")
    parser.add_argument("--states", type=int, default=4096, help="profiled scored states")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--output", type=Path, default=OUT, help="the result JSON")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    n = 20_000
    obs = torch.randn(n, OBS, generator=g)
    data = TensorDict(
        {
            "observation": obs,
            "achieved_goal": obs[:, 3:6],
            "action": torch.rand(n, ACT, generator=g) * 2 - 1,
            "next": {"achieved_goal": obs[:, 3:6] + 0.01 * torch.randn(n, GOAL, generator=g)},
        },
        batch_size=[n],
    )
    model = GaussianTransitionModel(OBS, ACT, GOAL, variance_head="spectral")
    rb = ReplayBuffer(storage=LazyTensorStorage(n))
    rb.extend(data)
    scorer = CAIScorer(model, Bounded(-1.0, 1.0, shape=(ACT,)), num_samples=32, seed=0)
    trainer = CAITrainer(
        TransitionModelLoss(model, target_scale=50.0), scorer, rb, progress=False, seed=0
    )
    trainer.train(20)  # warm-up
    states = obs[: args.states]
    scorer.score(states)

    # FLOPs per step / per state, counted once; then the plain (unprofiled) timings
    step_flops = counted_flops(lambda: trainer.train(1))
    state_flops = counted_flops(lambda: scorer.score(states[:256])) / 256
    peak = {  # the shapes each phase multiplies most: a hidden layer at batch 500, a scoring chunk
        "train_500x256x256": peak_gflop_per_s(500, 256, 256, 200),
        "score_chunk_x256x256": peak_gflop_per_s(scorer.chunk_size * 32, 256, 256, 50),
    }
    s_per_step = timed_s(lambda: trainer.train(args.train_steps)) / args.train_steps
    s_per_state = timed_s(lambda: scorer.score(states)) / args.states
    train = {
        "ms_per_step": s_per_step * 1e3,
        "gflop_per_step": step_flops / 1e9,
        "gflop_per_s": step_flops / s_per_step / 1e9,
        "of_peak": step_flops / s_per_step / 1e9 / peak["train_500x256x256"],
        "profiled_self_time_share": profiled_shares(lambda: trainer.train(args.train_steps)),
    }
    score = {
        "states_per_s": 1 / s_per_state,
        "mflop_per_state": state_flops / 1e6,
        "gflop_per_s": state_flops / s_per_state / 1e9,
        "of_peak": state_flops / s_per_state / 1e9 / peak["score_chunk_x256x256"],
        "profiled_self_time_share": profiled_shares(lambda: scorer.score(states)),
    }
    result = {
        "command": "python benchmarks/cai_compute_bound.py",
        "host": host_info(),
        "model": "GaussianTransitionModel(25, 4, 3), spectral variance head, 4 x 256, SigmoidTanh",
        "train_steps": args.train_steps,
        "batch_size": trainer.batch_size,
        "states": args.states,
        "num_samples": scorer.num_samples,
        "note": "gflop_per_s: the phase's counted FLOPs (matmuls) over its whole plain wall "
        "time; of_peak: that over plain torch.mm on the phase's main shape in the same process; "
        "the shares are of op self time under torch.profiler, which adds per-op overhead",
        "train": train,
        "score": score,
        "peak_gflop_per_s": peak,
    }
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
