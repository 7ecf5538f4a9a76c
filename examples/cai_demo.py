"""Causal Action Influence in two minutes: detect when the agent controls the object (Slide1D).

The short demo of torchrl_oc (thesis ch. 5; Seitzer, Schölkopf & Martius, "Causal Influence
Detection for Improving Efficiency in Reinforcement Learning", NeurIPS 2021,
https://arxiv.org/abs/2106.03443). The loop, written out:

1. collect random-policy episodes of the batched ``Slide1D`` env, which labels every transition
   with the exact ground truth ``("next", "control")``;
2. fit a :class:`~torchrl_oc.modules.transition_model.GaussianTransitionModel` of the object's
   next position with :class:`~torchrl_oc.objectives.transition.TransitionModelLoss`;
3. score held-out states with :class:`~torchrl_oc.cai.scorer.CAIScorer` (``"cai_score"`` =
   ``C(s_t)``, the mutual information between action and next object state);
4. report ROC-AUC / AP / best F1 of CAI against the labels, next to the entropy baseline.

Usage::

    python examples/cai_demo.py --output-dir runs/demo

Writes ``cai_demo.csv`` (one row per held-out transition), ``cai_demo.json`` (metrics, config,
timings) and ``cai_demo.png`` (ROC curves and one episode's influence trace).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import time
from pathlib import Path

import matplotlib.pyplot as plt
import torch
from torch import nn

from torchrl_oc.cai.datasets import make_slide1d_detection_data, split_episodes
from torchrl_oc.cai.evaluation import evaluate_influence_detection
from torchrl_oc.cai.scorer import CAIScorer
from torchrl_oc.cai.training import fit_transition_model
from torchrl_oc.envs import make_env
from torchrl_oc.metrics.detection import roc_curve
from torchrl_oc.modules.transition_model import GaussianTransitionModel
from torchrl_oc.objectives.transition import TransitionModelLoss


@dataclasses.dataclass
class Config:
    """Demo settings (defaults finish in about a minute on 2 CPU cores)."""

    episodes: int = 2000
    """random-policy Slide1D episodes (30 steps each); 20 % are held out"""
    epochs: int = 40
    """passes of the transition model over the training transitions"""
    num_samples: int = 32
    """K, the candidate actions per state of the CAI estimator"""
    seed: int = 0
    """seeds data collection, training and the scorer"""
    output_dir: Path = Path("runs/demo")
    """where the CSV, JSON and PNG go"""


def parse_config() -> Config:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    types = {"int": int, "Path": Path}  # field types are strings (postponed annotations)
    for field in dataclasses.fields(Config):
        flag = f"--{field.name.replace('_', '-')}"
        parser.add_argument(flag, type=types[field.type], default=field.default)
    return Config(**vars(parser.parse_args()))


def plot(test, metrics: dict, path: Path) -> None:
    """ROC curves of CAI and entropy; CAI over the held-out episode with most control steps."""
    labels = test["next", "control"].reshape(-1)
    fig, (roc_ax, trace_ax) = plt.subplots(1, 2, figsize=(11, 4))
    for name, key in (("cai", "cai_score"), ("entropy", "cai_entropy")):
        fpr, tpr, _ = roc_curve(test[key].reshape(-1).double(), labels)
        roc_ax.plot(fpr, tpr, label=f"{name} (AUC {metrics[name]['auc']:.3f})")
    roc_ax.plot([0, 1], [0, 1], "k:", lw=0.8)
    roc_ax.set(xlabel="false positive rate", ylabel="true positive rate", title="Slide1D: ROC")
    roc_ax.legend(loc="lower right")

    episode = int(test["next", "control"].squeeze(-1).sum(-1).argmax())
    scores = test[episode]["cai_score"].squeeze(-1)
    control = test[episode]["next", "control"].squeeze(-1)
    steps = torch.arange(scores.numel())
    trace_ax.bar(
        steps[control],
        scores.max().item(),
        width=1.0,
        color="tab:green",
        alpha=0.2,
        label="agent in control (ground truth)",
    )
    trace_ax.plot(steps, scores, "o-", color="tab:blue", label="CAI score C(s_t)")
    trace_ax.set(xlabel="step t", ylabel="C(s_t) [nats]", title=f"held-out episode {episode}")
    trace_ax.legend(loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def write_csv(test, path: Path) -> None:
    """One row per held-out transition: episode, step, scores and labels."""
    flat = test.reshape(-1)
    episodes, steps = torch.meshgrid(
        torch.arange(test.shape[0]), torch.arange(test.shape[1]), indexing="ij"
    )
    columns = {
        "episode": episodes.reshape(-1),
        "step": steps.reshape(-1),
        "cai_score": flat["cai_score"].reshape(-1),
        "entropy": flat["cai_entropy"].reshape(-1),
        "control": flat["next", "control"].reshape(-1).int(),
        "contact": flat["next", "contact"].reshape(-1).int(),
    }
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(columns)
        writer.writerows(zip(*(c.tolist() for c in columns.values())))


def main() -> None:
    config = parse_config()
    config.output_dir.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(config.seed)
    # small MLP updates: one thread is fastest here, and two stall when the other core is busy
    torch.set_num_threads(1)
    timings = {}

    start = time.perf_counter()
    data = make_slide1d_detection_data(
        num_episodes=config.episodes, seed=config.seed, progress=True
    )
    train, test = split_episodes(data, held_out_fraction=0.2, seed=config.seed)
    timings["collect_s"] = time.perf_counter() - start

    model = GaussianTransitionModel(
        observation_dim=data["observation"].shape[-1],
        action_dim=data["action"].shape[-1],
        target_dim=data["achieved_goal"].shape[-1],
        num_cells=256,
        depth=3,
        activation_class=nn.ReLU,
        min_var=1e-4,
    )
    loss = TransitionModelLoss(model, target_scale=10.0)  # object moves ~0.1 per step
    start = time.perf_counter()
    history = fit_transition_model(
        loss, train, epochs=config.epochs, seed=config.seed, progress=True, desc="fit model"
    )
    timings["train_s"] = time.perf_counter() - start

    action_spec = make_env("Slide1D").action_spec
    scorer = CAIScorer(
        model,
        action_spec,
        num_samples=config.num_samples,
        entropy_key="cai_entropy",
        seed=config.seed,
    )
    start = time.perf_counter()
    test = scorer(test)
    timings["score_s"] = time.perf_counter() - start

    metrics = evaluate_influence_detection(test, {"cai": "cai_score", "entropy": "cai_entropy"})
    for name, values in metrics.items():
        print(f"{name:8s} AUC {values['auc']:.3f}  AP {values['ap']:.3f}  F1 {values['f1']:.3f}")

    out = config.output_dir
    write_csv(test, out / "cai_demo.csv")
    plot(test, metrics, out / "cai_demo.png")
    summary = {
        "config": {k: str(v) for k, v in dataclasses.asdict(config).items()},
        "metrics": metrics,
        "final_train_nll": history["final_train_nll"],
        "timings_s": {k: round(v, 2) for k, v in timings.items()},
    }
    (out / "cai_demo.json").write_text(json.dumps(summary, indent=2))
    print(f"wrote {out / 'cai_demo.csv'}, {out / 'cai_demo.json'}, {out / 'cai_demo.png'}")


if __name__ == "__main__":
    main()
