"""torch.tanh against SigmoidTanh (2 sigmoid(2x) - 1) in the CAI transition model, on this host.

The CAI transition model of Seitzer, Schölkopf & Martius 2021 (https://arxiv.org/abs/2106.03443;
4 x 256 tanh layers, the authors' release) is trained and queried online in every CAI run: a
model step at batch 500 and the scoring of 32 candidate actions per state. This script measures,
one torch thread, interleaving the two activations round by round (so that both see the same
machine state), and reports medians over the rounds:

- the activation alone: forward at ``[500, 256]`` (a training step's hidden layer), forward and
  backward, and in place at ``[4096, 256]`` (a scoring chunk: 128 states x 32 actions);
- ``CAITrainer.train`` milliseconds per step (``GaussianTransitionModel`` with the spectral
  variance head, batch 500, Adam 8e-4 / betas (0.9, 0.9)) from the same weights and batches;
- ``CAIScorer`` states per second (32 actions per state);
- how far apart the two are: the largest difference of the activations, of the scores of one
  model, and of the NLL after the same training steps.

Writes ``benchmarks/results/tanh_speed.json`` with the host::

    python benchmarks/tanh_speed.py
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import torch
from tensordict import TensorDict
from torch import nn
from torchrl.data import Bounded, LazyTensorStorage, ReplayBuffer

from torchrl_oc.cai import CAIScorer, CAITrainer
from torchrl_oc.modules import GaussianTransitionModel, SigmoidTanh, sigmoid_tanh_
from torchrl_oc.objectives import TransitionModelLoss
from torchrl_oc.utils.host import host_info

OUT = Path(__file__).resolve().parent / "results" / "tanh_speed.json"
OBS, ACT, GOAL = 25, 4, 3  # FetchPickAndPlace: observation, action, achieved goal
ACTIVATIONS = {"torch.tanh": nn.Tanh, "SigmoidTanh": SigmoidTanh}


def best_ms(fn, repeats: int) -> float:
    """Median milliseconds of ``fn()`` over ``repeats`` calls (after one warm-up call)."""
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append((time.perf_counter() - start) * 1e3)
    return statistics.median(times)


def transitions(n: int, seed: int) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, OBS, generator=g)
    goal = obs[:, 3:6]
    return TensorDict(
        {
            "observation": obs,
            "achieved_goal": goal,
            "action": torch.rand(n, ACT, generator=g) * 2 - 1,
            "next": {"achieved_goal": goal + 0.01 * torch.randn(n, GOAL, generator=g)},
        },
        batch_size=[n],
    )


def build(activation: type[nn.Module], seed: int, data: TensorDict):
    torch.manual_seed(seed)
    model = GaussianTransitionModel(
        OBS, ACT, GOAL, activation_class=activation, variance_head="spectral"
    )
    spec = Bounded(-1.0, 1.0, shape=(ACT,))
    rb = ReplayBuffer(storage=LazyTensorStorage(len(data)))
    rb.extend(data)
    scorer = CAIScorer(model, spec, num_samples=32, seed=seed)
    trainer = CAITrainer(
        TransitionModelLoss(model, target_scale=50.0), scorer, rb, progress=False, seed=seed
    )
    return model, scorer, trainer


def op_round(repeats: int) -> dict[str, dict[str, float]]:
    x = torch.randn(500, 256)
    xg = x.clone().requires_grad_(True)
    chunk = torch.randn(4096, 256)
    act = SigmoidTanh()

    def fwd_bwd(f):
        return lambda: f(xg).sum().backward()

    return {
        "forward_500x256_ms": {
            "torch.tanh": best_ms(lambda: torch.tanh(x), repeats),
            "SigmoidTanh": best_ms(lambda: act(x), repeats),
        },
        "forward_backward_500x256_ms": {
            "torch.tanh": best_ms(fwd_bwd(torch.tanh), repeats),
            "SigmoidTanh": best_ms(fwd_bwd(act), repeats),
        },
        "in_place_4096x256_ms": {
            "torch.tanh": best_ms(lambda: torch.tanh_(chunk.clone()), repeats),
            "SigmoidTanh": best_ms(lambda: sigmoid_tanh_(chunk.clone()), repeats),
        },
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5, help="interleaved rounds")
    parser.add_argument("--repeats", type=int, default=50, help="calls per op timing")
    parser.add_argument("--train-steps", type=int, default=100, help="model steps per round")
    parser.add_argument("--states", type=int, default=4096, help="states scored per round")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--output", type=Path, default=OUT)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    data = transitions(20_000, seed=0)
    states = transitions(args.states, seed=1)["observation"]
    built = {name: build(cls, 0, data) for name, cls in ACTIVATIONS.items()}
    rounds = []
    for r in range(args.rounds):
        row = op_round(args.repeats)
        row["model_step_ms"], row["scoring_states_per_s"] = {}, {}
        order = list(built) if r % 2 == 0 else list(reversed(built))
        for name in order:
            _, scorer, trainer = built[name]
            out = trainer.train(args.train_steps)
            row["model_step_ms"][name] = out["train_s"] / args.train_steps * 1e3
            start = time.perf_counter()
            scorer.score(states)
            row["scoring_states_per_s"][name] = args.states / (time.perf_counter() - start)
        row["load_1min"] = host_info()["load_1min"]
        rounds.append(row)
        print(json.dumps(row), flush=True)

    # how far apart: the same weights and batches, trained for the same steps
    x = torch.linspace(-10, 10, 200_001)
    fresh = {name: build(cls, 0, data) for name, cls in ACTIVATIONS.items()}
    scores, nll = {}, {}
    for name, (_, scorer, trainer) in fresh.items():
        nll[name] = trainer.train(200)["nll_last"]
        scores[name] = scorer.score(states)["cai_score"]
    base, new = "torch.tanh", "SigmoidTanh"
    medians = {
        key: {name: statistics.median(row[key][name] for row in rounds) for name in ACTIVATIONS}
        for key in rounds[0]
        if key != "load_1min"
    }
    result = {
        "command": "python benchmarks/tanh_speed.py"
        + (f" --rounds {args.rounds}" if args.rounds != 5 else ""),
        "host": host_info(),
        "rounds": rounds,
        "median": medians,
        "speedup_SigmoidTanh": {
            key: (v[new] / v[base] if key == "scoring_states_per_s" else v[base] / v[new])
            for key, v in medians.items()
        },
        "difference": {
            "activation_max_abs_float32": float((SigmoidTanh()(x) - torch.tanh(x)).abs().max()),
            "scores_max_abs_after_200_steps": float((scores[new] - scores[base]).abs().max()),
            "scores_max_abs_relative": float(
                ((scores[new] - scores[base]).abs() / scores[base].abs().clamp_min(1e-6)).max()
            ),
            "nll_last_after_200_steps": nll,
        },
    }
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps({k: result[k] for k in ("speedup_SigmoidTanh", "difference")}, indent=1))


if __name__ == "__main__":
    main()
