"""Causal influence detection benchmark (thesis ch. 5; CAI paper Table 1, Fig. 2, thesis Fig. 5.2).

Measures how well causal action influence (CAI, https://arxiv.org/abs/2106.03443) detects the
steps at which the agent is in control of the object, against ground-truth control labels:

1. collect labelled episodes (Slide1D: random policy, exact labels; FetchPickAndPlace: random
   plus noisy scripted pick-and-place episodes, counterfactual labels), split by episode into
   train / held-out;
2. train a :class:`~torchrl_oc.modules.transition_model.GaussianTransitionModel` of the object
   position change with :class:`~torchrl_oc.objectives.transition.TransitionModelLoss`
   (Adam 8e-4, betas (0.9, 0.9), batch 500; detection-study MLP 3 x 256 ReLU; target scale 50
   for Fetch, 10 for Slide1D);
3. score the held-out states with :class:`~torchrl_oc.cai.scorer.CAIScorer` (K = 64) and report
   AUC / AP / best F1 of CAI and of the baselines: the same model's entropy ``H(S'_j | s)`` and
   simulator contacts;
4. plot ROC curves and CAI over held-out episodes with control and contact steps marked.

Choices beyond the reference settings, all measured (the ``"experiments"`` table of the JSON
lists the Fetch tuning runs; every choice was made on a validation split, never on the test
split):

- a variance floor ``min_var`` of 1e-4 (scaled target units) instead of 1e-8: the object's next
  position is deterministic when the agent has no control, so with a 1e-8 floor the model's
  variance collapses there and tiny action-dependent errors of its mean become large KLs
  (Slide1D, 60 epochs: AUC 0.964 / AP 0.913 with 1e-8, 0.998 / 0.992 with 1e-4);
- a cosine learning-rate decay to 0 (``--no-lr-decay`` turns it off): at a constant rate the
  NLL of such near-deterministic targets oscillates and the last iterate decides the metrics;
- early stopping: ``--val-fraction`` (10 %) of the *training* episodes form a validation split;
  the model is trained by :func:`~torchrl_oc.cai.training.fit_transition_model` and the weights
  of the epoch with the lowest validation NLL are kept (``--no-restore-best`` keeps the last).
  The Fetch model overfits heavily (train NLL -9.7, validation best around epoch 30, held-out NLL
  of the last iterate > 0), and the last iterate's CAI is worse;
- Fetch only: 1000 episodes (not 600), 80 epochs, batch 256 (not 500), AdamW weight decay 0.1.
  A 4 x 256 tanh model (the RL configuration) detects far worse here (AUC ~0.89); K = 32 and
  K = 64 give the same metrics, K = 64 (the detection study's) is kept.

Writes ``<output-dir>/influence_detection.json`` (merged per env, with the command line) and
``<output-dir>/influence_detection.png``.

Usage::

    python benchmarks/influence_detection.py                       # both envs, defaults
    python benchmarks/influence_detection.py --env Slide1D --epochs 20
"""

from __future__ import annotations

import argparse
import json
import platform
import shlex
import sys
import time
from pathlib import Path

import torchrl_oc  # noqa: F401  (first: sets MUJOCO_GL, imports torchrl before mujoco)

# isort: split

import gymnasium as gym
import gymnasium_robotics
import matplotlib.pyplot as plt
import numpy as np
import torch
from tensordict import TensorDict
from torch import nn
from tqdm.auto import tqdm

from torchrl_oc.cai.datasets import (
    make_fetch_detection_data,
    make_slide1d_detection_data,
    split_episodes,
)
from torchrl_oc.cai.evaluation import evaluate_influence_detection
from torchrl_oc.cai.scorer import CAIScorer
from torchrl_oc.cai.scripted_policies import FetchPickAndPlacePolicy
from torchrl_oc.cai.training import fit_transition_model
from torchrl_oc.envs import make_env
from torchrl_oc.envs.control_labels import CounterfactualControlWrapper
from torchrl_oc.metrics.detection import roc_curve
from torchrl_oc.modules.transition_model import GaussianTransitionModel
from torchrl_oc.objectives.transition import TransitionModelLoss

gym.register_envs(gymnasium_robotics)

ENVS = ("Slide1D", "FetchPickAndPlace")
#: paper (CAI, Table 1) values, for the report
PAPER = {
    "Slide1D": {
        "cai": (1.00, 0.98, 0.95),
        "entropy": (0.96, 0.47, 0.50),
        "contacts": (0.89, 0.78, 0.88),
    },
    "FetchPickAndPlace": {
        "cai": (0.97, 0.96, 0.89),
        "entropy": (0.84, 0.73, 0.78),
        "contacts": (0.79, 0.77, 0.73),
    },
}


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", choices=(*ENVS, "all"), default="all")
    p.add_argument(
        "--episodes",
        type=int,
        default=None,
        help="episodes per env (Fetch: half random, half scripted); "
        "default 2000 for Slide1D, 1000 for Fetch",
    )
    p.add_argument(
        "--epochs",
        type=int,
        default=None,
        help="training epochs over the train split (default 60 Slide1D, 80 Fetch)",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--num-samples", type=int, default=64, help="K, CAI candidate actions")
    p.add_argument("--held-out", type=float, default=0.2, help="fraction of held-out episodes")
    p.add_argument(
        "--batch-size",
        type=int,
        default=None,
        help="minibatch size (default 500, the reference, for Slide1D; 256 for Fetch)",
    )
    p.add_argument("--lr", type=float, default=8e-4)
    p.add_argument(
        "--min-var",
        type=float,
        default=1e-4,
        help="variance floor of the model, in scaled target units (see the module docstring)",
    )
    p.add_argument("--no-lr-decay", action="store_true", help="constant lr (no cosine decay)")
    p.add_argument(
        "--weight-decay",
        type=float,
        default=None,
        help="AdamW decoupled weight decay (default 0 for Slide1D, 0.1 for Fetch)",
    )
    p.add_argument(
        "--val-fraction",
        type=float,
        default=0.1,
        help="fraction of the *training* episodes kept aside as a validation split (validation "
        "NLL per epoch, best-weights restore, validation metrics); 0 disables it",
    )
    p.add_argument(
        "--no-restore-best",
        action="store_true",
        help="keep the last weights instead of those of the best validation-NLL epoch",
    )
    p.add_argument("--num-cells", type=int, default=256)
    p.add_argument("--depth", type=int, default=3)
    p.add_argument("--activation", choices=("relu", "tanh"), default="relu")
    p.add_argument(
        "--validate-labels",
        type=int,
        default=10,
        help="Fetch: episodes labelled without gate and tol, to check both",
    )
    p.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch threads (1 is 4x faster than 2 on the shared 2-core machine)",
    )
    p.add_argument("--output-dir", type=Path, default=Path(__file__).parent / "results")
    p.add_argument(
        "--data-cache",
        type=Path,
        default=None,
        help="folder to save / reload the collected episodes (per env, episodes, seed)",
    )
    p.add_argument("--no-progress", action="store_true")
    return p.parse_args(argv)


def collect(env_name: str, args) -> tuple[object, dict]:
    progress = not args.no_progress
    if env_name == "Slide1D":
        episodes = args.episodes or 2000
        data = make_slide1d_detection_data(
            num_episodes=episodes, batch_size=100, seed=args.seed, progress=progress
        )
        info = {"episodes": episodes, "policy": "uniform random"}
    else:
        episodes = args.episodes or 1000
        n_random = episodes // 2
        data = make_fetch_detection_data(
            env_name,
            num_random_episodes=n_random,
            num_scripted_episodes=episodes - n_random,
            seed=args.seed,
            progress=progress,
        )
        info = {
            "episodes": episodes,
            "random_episodes": n_random,
            "scripted_episodes": episodes - n_random,
            "policy": "uniform random + FetchPickAndPlacePolicy(noise_std=0.2, random_prob=0.1, "
            "retreat_step ~ U[15, 50) per episode)",
            "control_labels": "CounterfactualControlWrapper defaults (16 box corners + real "
            "action, tol 1e-6 m, gate 0.2 m)",
        }
    return data, info


def validate_fetch_labels(env_name: str, episodes: int, seed: int) -> dict:
    """Label scripted and random episodes with the gate off and every spread recorded.

    Checks the two choices of the control labels: ``tol`` must lie in the gap between the
    spread of unreachable objects and the smallest spread of real interactions, and the
    distance gate must exceed the largest gripper-object distance of any controlled step.
    """
    gym_name = {"FetchPickAndPlace": "FetchPickAndPlace-v4", "FetchPush": "FetchPush-v4"}[env_name]
    env = CounterfactualControlWrapper(
        gym.make(gym_name, max_episode_steps=50), gate_distance=None, tol=0.0
    )
    env.action_space.seed(seed)
    policy = FetchPickAndPlacePolicy(generator=torch.Generator().manual_seed(seed))
    spreads, dists = [], []
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + 10_000 + ep)
        for _ in range(50):
            if ep % 2:
                td = TensorDict(
                    observation=torch.as_tensor(obs["observation"], dtype=torch.float32),
                    desired_goal=torch.as_tensor(obs["desired_goal"], dtype=torch.float32),
                )
                action = policy(td)["action"].numpy().astype(np.float64)
            else:
                action = env.action_space.sample()
            dists.append(float(np.linalg.norm(obs["observation"][6:9])))
            obs, _, _, _, info = env.step(action)
            spreads.append(info["control_spread"])
    env.close()
    spreads, dists = np.array(spreads), np.array(dists)
    moved = spreads > 0
    return {
        "episodes": episodes,
        "transitions": int(spreads.size),
        "fraction_spread_nonzero": float(moved.mean()),
        "min_nonzero_spread_m": float(spreads[moved].min()) if moved.any() else None,
        "max_spread_beyond_0.2m_m": float(spreads[dists > 0.2].max())
        if (dists > 0.2).any()
        else None,
        "max_gripper_object_distance_when_spread_nonzero_m": float(dists[moved].max())
        if moved.any()
        else None,
        "labels_changed_by_gate_0.2m": int((moved & (dists > 0.2)).sum()),
        "note": "gate off, tol 0; half random, half scripted episodes. tol (1e-6 m) must lie "
        "below min_nonzero_spread_m; the gate (0.2 m) above the max distance.",
    }


@torch.no_grad()
def held_out_nll(model, loss_fn, test) -> float:
    model.eval()
    return float(loss_fn(test.reshape(-1))["loss_transition"])


def pick_episodes(test) -> tuple[int, int]:
    """A held-out episode with a brief interaction, and one with the most controlled steps."""
    n_control = test["next", "control"][..., 0].sum(-1)
    brief = torch.nonzero((n_control >= 1) & (n_control <= 6)).reshape(-1)
    most = int(n_control.argmax())
    if brief.numel() == 0:
        brief = torch.nonzero(n_control >= 1).reshape(-1)
    brief_idx = (
        int(brief[0])
        if brief.numel() and int(brief[0]) != most
        else int(n_control.argsort()[len(n_control) // 2])
    )
    return brief_idx, most


def run_env(env_name: str, args) -> tuple[dict, dict]:
    timings = {}
    torch.manual_seed(args.seed)
    t0 = time.perf_counter()
    cache = None
    if args.data_cache is not None:
        cache = args.data_cache / f"{env_name}_{args.episodes}_{args.seed}.pt"
    if cache is not None and cache.exists():
        data, data_info = torch.load(cache, weights_only=False)
        data_info = {**data_info, "loaded_from_cache": str(cache)}
    else:
        data, data_info = collect(env_name, args)
        data_info["collect_s"] = round(time.perf_counter() - t0, 2)
        if cache is not None:
            cache.parent.mkdir(parents=True, exist_ok=True)
            torch.save((data, data_info), cache)
    timings["collect_s"] = time.perf_counter() - t0
    train, test = split_episodes(data, held_out_fraction=args.held_out, seed=args.seed)
    val = None
    if args.val_fraction > 0:
        # carved from the training episodes only: the test split is never used for choices
        train, val = split_episodes(train, held_out_fraction=args.val_fraction, seed=args.seed + 1)
    env = make_env(env_name) if env_name == "Slide1D" else make_env(env_name, max_episode_steps=50)
    action_spec = env.action_spec
    env.close()
    obs_dim = data["observation"].shape[-1]
    act_dim = data["action"].shape[-1]
    target_dim = data["achieved_goal"].shape[-1]
    target_scale = 50.0 if env_name.startswith("Fetch") else 10.0
    epochs = args.epochs or (60 if env_name == "Slide1D" else 80)
    batch_size = args.batch_size or (500 if env_name == "Slide1D" else 256)
    weight_decay = args.weight_decay
    if weight_decay is None:
        weight_decay = 0.0 if env_name == "Slide1D" else 0.1
    activation = {"relu": nn.ReLU, "tanh": nn.Tanh}[args.activation]
    model = GaussianTransitionModel(
        obs_dim,
        act_dim,
        target_dim,
        num_cells=args.num_cells,
        depth=args.depth,
        activation_class=activation,
        input_norm="batchnorm",
        min_var=args.min_var,
    )
    loss_fn = TransitionModelLoss(model, target_scale=target_scale)
    t0 = time.perf_counter()
    history = fit_transition_model(
        loss_fn,
        train,
        epochs=epochs,
        batch_size=batch_size,
        lr=args.lr,
        weight_decay=weight_decay,
        lr_schedule="constant" if args.no_lr_decay else "cosine",
        validation_data=val,
        restore_best=val is not None and not args.no_restore_best,
        seed=args.seed,
        progress=not args.no_progress,
        desc=f"{env_name} train",
    )
    timings["train_s"] = time.perf_counter() - t0
    training = {
        k: [round(x, 4) for x in v] if isinstance(v, list) else v for k, v in history.items()
    }
    training["held_out_nll"] = held_out_nll(model, loss_fn, test)

    scorer = CAIScorer(
        model,
        action_spec,
        num_samples=args.num_samples,
        entropy_key="cai_entropy",
        seed=args.seed,
    )
    t0 = time.perf_counter()
    test = scorer(test)
    timings["score_s"] = time.perf_counter() - t0
    # the bf16 path, with the same candidate actions (same seed): does it detect as well?
    scorer_bf16 = CAIScorer(
        model,
        action_spec,
        num_samples=args.num_samples,
        out_key="cai_score_bf16",
        autocast_dtype=torch.bfloat16,
        seed=args.seed,
    )
    t0 = time.perf_counter()
    test = scorer_bf16(test)
    timings["score_bf16_s"] = time.perf_counter() - t0
    bf16_error = (test["cai_score_bf16"] - test["cai_score"]).abs()
    validation_metrics = None
    if val is not None:
        val = scorer(val)
        validation_metrics = evaluate_influence_detection(
            val, {"cai": "cai_score", "entropy": "cai_entropy"}
        )
    if env_name == "Slide1D":
        # Slide1D's ("next", "contact"): the agent pushed the object during step t
        test["contact_any"] = test["next", "contact"]
    else:
        # Fetch contacts are read after a step: contact at s_t or at s_{t+1}
        test["contact_any"] = test["contact"] | test["next", "contact"]
    metrics = evaluate_influence_detection(
        test,
        {
            "cai": "cai_score",
            "cai_bf16": "cai_score_bf16",
            "entropy": "cai_entropy",
            "contacts": "contact_any",
        },
    )
    result = {
        "env": env_name,
        "bf16_vs_fp32_score_abs_error": {
            "max": float(bf16_error.max()),
            "mean": float(bf16_error.mean()),
            "fp32_score_mean": float(test["cai_score"].mean()),
        },
        "data": {
            **data_info,
            "steps_per_episode": int(data.shape[1]),
            "train_transitions": int(train.numel()),
            "validation_transitions": 0 if val is None else int(val.numel()),
            "held_out_transitions": int(test.numel()),
            "train_positive_rate": float(train["next", "control"].float().mean()),
        },
        "model": {
            "class": "GaussianTransitionModel",
            "observation_dim": obs_dim,
            "action_dim": act_dim,
            "target_dim": target_dim,
            "num_cells": args.num_cells,
            "depth": args.depth,
            "activation": activation.__name__,
            "input_norm": "batchnorm",
            "target_scale": target_scale,
            "min_var": model.min_var,
            "optimizer": f"AdamW(lr={args.lr}, betas=(0.9, 0.9), weight_decay={weight_decay})",
            "weights": "last epoch"
            if val is None or args.no_restore_best
            else "best validation-NLL epoch (validation split of the training episodes)",
            "lr_schedule": "constant" if args.no_lr_decay else "cosine to 0 over training",
            "batch_size": batch_size,
            "epochs": epochs,
        },
        "training": training,
        "scorer": {"num_samples": args.num_samples, "kl_method": "average"},
        "metrics": metrics,
        "validation_metrics": validation_metrics,
        "paper_table1_auc_ap_f1": PAPER[env_name],
        "timings_s": {k: round(v, 2) for k, v in timings.items()},
    }
    if env_name.startswith("Fetch") and args.validate_labels > 0:
        t0 = time.perf_counter()
        result["label_validation"] = validate_fetch_labels(
            env_name, args.validate_labels, args.seed
        )
        result["timings_s"]["label_validation_s"] = round(time.perf_counter() - t0, 2)
    return result, {"test": test}


def plot(results: dict, tensors: dict, path: Path) -> None:
    names = list(results)
    fig, axes = plt.subplots(len(names), 3, figsize=(15, 3.6 * len(names)), squeeze=False)
    for row, name in zip(axes, names):
        test = tensors[name]["test"]
        labels = test["next", "control"].reshape(-1)
        ax = row[0]
        for score_name, key in (
            ("CAI", "cai_score"),
            ("Entropy", "cai_entropy"),
            ("Contacts", "contact_any"),
        ):
            fpr, tpr, _ = roc_curve(test[key].reshape(-1).double(), labels)
            auc = results[name]["metrics"][score_name.lower()]["auc"]
            ax.plot(fpr, tpr, label=f"{score_name} (AUC {auc:.3f})")
        ax.plot([0, 1], [0, 1], "k:", lw=0.8)
        ax.set(xlabel="false positive rate", ylabel="true positive rate")
        ax.set_title(f"{name}: ROC on held-out steps", fontsize=10)
        ax.legend(loc="lower right", fontsize=8)
        for ax, idx, title in zip(
            row[1:], pick_episodes(test), ("brief interaction", "most controlled steps")
        ):
            ep = test[idx]
            cai = ep["cai_score"][:, 0].numpy()
            control = ep["next", "control"][:, 0].numpy()
            contact = ep["contact_any"][:, 0].numpy()
            steps = np.arange(len(cai))
            top = max(float(cai.max()) * 1.1, 0.5)
            ax.fill_between(
                steps,
                0,
                top,
                where=control,
                step="mid",
                color="tab:green",
                alpha=0.2,
                label="agent in control",
            )
            ax.plot(steps, cai, "k.-", label="CAI score")
            ax.plot(
                steps[contact],
                np.full(contact.sum(), top * 0.95),
                "rv",
                label="agent makes contact",
            )
            ax.set(
                xlabel="step t",
                ylabel="CAI  C(s_t)",
                ylim=(min(0, float(cai.min())), top),
            )
            ax.set_title(f"{name}: held-out episode {idx}\n({title})", fontsize=10)
            ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> dict:
    args = parse_args(argv)
    argv = sys.argv[1:] if argv is None else list(argv)
    command = shlex.join(["python", "benchmarks/influence_detection.py", *argv])
    args.output_dir.mkdir(parents=True, exist_ok=True)
    threads = torch.get_num_threads()
    torch.set_num_threads(args.threads)
    try:
        return _run(args, command)
    finally:
        torch.set_num_threads(threads)


def _run(args, command: str) -> dict:
    envs = ENVS if args.env == "all" else (args.env,)
    json_path = args.output_dir / "influence_detection.json"
    previous = json.loads(json_path.read_text()) if json_path.exists() else {}
    results, tensors = {}, {}
    t_start = time.perf_counter()
    for name in envs:
        results[name], tensors[name] = run_env(name, args)
        results[name]["command"] = command
        m = results[name]["metrics"]
        tqdm.write(
            f"{name}: "
            + ", ".join(
                f"{k} AUC {v['auc']:.3f} AP {v['ap']:.3f} F1 {v['f1']:.3f}" for k, v in m.items()
            )
        )
    from torchrl_oc.utils.host import host_info

    out = {
        "command": command,
        "host": host_info(),
        "machine": {
            "python": platform.python_version(),
            "torch": torch.__version__,
            "threads": torch.get_num_threads(),
            "processor": platform.processor(),
        },
        "total_s": round(time.perf_counter() - t_start, 1),
        "envs": {**previous.get("envs", {}), **results},
    }
    if "experiments" in previous:  # the documented tuning runs (written separately, kept)
        out["experiments"] = previous["experiments"]
    json_path.write_text(json.dumps(out, indent=2, default=str))
    plot(results, tensors, args.output_dir / "influence_detection.png")
    return out


if __name__ == "__main__":
    main()
