"""Speed and quality of the online CAI model update: fp32 vs bf16, variance heads (CAITrainer.train).

The online schedule of the CAI agents costs ~600,000 model updates over 3,000 episodes, so the
update step sets the wall-clock of every CAI variant. This measures ``CAITrainer.train`` (the code
path the RL runs use: batch 500, Adam 8e-4 / betas (0.9, 0.9), fused Adam on CPU) on labelled
FetchPickAndPlace transitions, once in fp32 and once under bf16 autocast, from the same initial
weights and the same batches, and reports per configuration: ms per update, the held-out NLL, and
the influence-detection ROC-AUC / AP of the trained model (scored in fp32 and in bf16)::

    python benchmarks/cai_model_update.py --steps 4000

Writes ``benchmarks/results/cai_model_update.json``. ``--variance-heads shared spectral`` also
compares the model's two variance heads (``GaussianTransitionModel(variance_head=...)``); results
are keyed ``<precision>`` for the shared head and ``<head>_<precision>`` otherwise::

    python benchmarks/cai_model_update.py --steps 4000 --episodes 400 --precisions fp32 bf16 \
        --variance-heads shared spectral --output benchmarks/results/cai_variance_head.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import torch
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from torchrl_oc.cai import CAIScorer, CAITrainer
from torchrl_oc.cai.datasets import make_fetch_detection_data, split_episodes
from torchrl_oc.cai.evaluation import evaluate_influence_detection
from torchrl_oc.envs import make_env
from torchrl_oc.modules import GaussianTransitionModel
from torchrl_oc.objectives import TransitionModelLoss
from torchrl_oc.utils.host import host_info

OUT = Path(__file__).resolve().parent / "results" / "cai_model_update.json"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=4000)
    parser.add_argument("--episodes", type=int, default=200, help="random + scripted, half each")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--output", type=Path, default=OUT)
    parser.add_argument(
        "--precisions", nargs="+", choices=("fp32", "bf16"), default=["fp32", "bf16"]
    )
    parser.add_argument(
        "--variance-heads", nargs="+", choices=("shared", "spectral"), default=["shared"]
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    load_before = os.getloadavg()

    data = make_fetch_detection_data(
        "FetchPickAndPlace",
        num_random_episodes=args.episodes // 2,
        num_scripted_episodes=args.episodes // 2,
        seed=args.seed,
        progress=True,
    )
    train, test = split_episodes(data, held_out_fraction=0.25, seed=args.seed)
    train, test = train.reshape(-1), test.reshape(-1)
    if "mask" in train.keys():
        train, test = train[train["mask"].reshape(-1)], test[test["mask"].reshape(-1)]
    env = make_env("FetchPickAndPlace")
    action_spec = env.action_spec
    env.close()

    dtypes = {"fp32": None, "bf16": torch.bfloat16}
    results = {}
    configs = [(head, precision) for head in args.variance_heads for precision in args.precisions]
    for head, precision in configs:
        name = precision if head == "shared" else f"{head}_{precision}"
        dtype = dtypes[precision]
        torch.manual_seed(args.seed)  # the same initial weights for both precisions of a head
        model = GaussianTransitionModel(25, 4, 3, variance_head=head)
        rb = TensorDictReplayBuffer(storage=LazyTensorStorage(train.numel()))
        rb.extend(train.select("observation", "action", "achieved_goal", ("next", "achieved_goal")))
        loss = TransitionModelLoss(model, target_scale=50.0)
        scorer = CAIScorer(model, action_spec, num_samples=32, seed=args.seed)
        trainer = CAITrainer(loss, scorer, rb, autocast_dtype=dtype, seed=args.seed, progress=True)
        trainer.train(50)  # warm-up (allocations), not timed
        start = time.perf_counter()
        stats = trainer.train(args.steps)
        elapsed = time.perf_counter() - start
        with torch.no_grad():
            loss.eval()
            nll = float(loss(test)["loss_transition"])
        detection = {}
        for score_dtype_name, score_dtype in (("fp32", None), ("bf16", torch.bfloat16)):
            s = CAIScorer(
                model, action_spec, num_samples=32, autocast_dtype=score_dtype, seed=args.seed
            )
            scored = s(test.clone())
            m = evaluate_influence_detection(scored, {"cai": "cai_score"})["cai"]
            detection[f"scored_{score_dtype_name}"] = {"auc": m["auc"], "ap": m["ap"]}
        results[name] = {
            "ms_per_update": 1000 * elapsed / args.steps,
            "train_nll_last": stats["nll_last"],
            "test_nll": nll,
            "detection": detection,
        }
        print(name, json.dumps(results[name]), flush=True)

    out = {
        "command": "python benchmarks/cai_model_update.py " + " ".join(sys.argv[1:]),
        "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "machine": {"platform": platform.platform(), "torch": torch.__version__},
        "host": host_info(),
        "threads": args.threads,
        "load_before": load_before,
        "load_after": os.getloadavg(),
        "setup": {
            "model": "GaussianTransitionModel(25, 4, 3): 4x256 tanh, batch-norm input",
            "variance_heads": args.variance_heads,
            "batch_size": 500,
            "steps": args.steps,
            "train_transitions": train.numel(),
            "test_transitions": test.numel(),
        },
        "results": results,
    }
    for head in args.variance_heads:
        prefix = "" if head == "shared" else f"{head}_"
        if f"{prefix}fp32" in results and f"{prefix}bf16" in results:
            out[f"speedup_{prefix}bf16"] = (
                results[f"{prefix}fp32"]["ms_per_update"]
                / results[f"{prefix}bf16"]["ms_per_update"]
            )
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
