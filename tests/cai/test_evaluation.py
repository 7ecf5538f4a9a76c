"""Tests of the CAI evaluation pieces: detection metrics, datasets, scripted policy, evaluation."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from torchrl_oc.cai.datasets import (
    collect_episodes,
    make_fetch_detection_data,
    make_slide1d_detection_data,
    split_episodes,
)
from torchrl_oc.cai.evaluation import evaluate_influence_detection
from torchrl_oc.cai.scripted_policies import FetchPickAndPlacePolicy
from torchrl_oc.envs import make_env
from torchrl_oc.metrics.detection import (
    average_precision,
    best_f1,
    detection_metrics,
    precision_recall_curve,
    roc_auc,
    roc_curve,
)

sklearn_metrics = pytest.importorskip("sklearn.metrics")


def random_case(seed, n=300, ties=False):
    g = torch.Generator().manual_seed(seed)
    labels = torch.rand(n, generator=g) < 0.3
    scores = torch.randn(n, generator=g) + 1.5 * labels
    if ties:
        scores = (scores * 2).round() / 2  # many tied scores
    return scores, labels


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("ties", [False, True])
def test_metrics_match_sklearn(seed, ties):
    scores, labels = random_case(seed, ties=ties)
    y, s = labels.numpy(), scores.numpy()
    assert float(roc_auc(scores, labels)) == pytest.approx(sklearn_metrics.roc_auc_score(y, s))
    assert float(average_precision(scores, labels)) == pytest.approx(
        sklearn_metrics.average_precision_score(y, s)
    )
    precision, recall, thresholds = precision_recall_curve(scores, labels)
    sk_p, sk_r, sk_t = sklearn_metrics.precision_recall_curve(y, s)
    torch.testing.assert_close(precision, torch.as_tensor(sk_p.copy(), dtype=torch.float64))
    torch.testing.assert_close(recall, torch.as_tensor(sk_r.copy(), dtype=torch.float64))
    torch.testing.assert_close(thresholds, torch.as_tensor(sk_t.copy(), dtype=torch.float64))
    sk_f1 = 2 * sk_p * sk_r / (sk_p + sk_r + 1e-300)
    f1, threshold = best_f1(scores, labels)
    assert float(f1) == pytest.approx(sk_f1.max())
    predicted = scores >= threshold
    assert sklearn_metrics.f1_score(y, predicted.numpy()) == pytest.approx(float(f1))
    fpr, tpr, _ = roc_curve(scores, labels)
    sk_fpr, sk_tpr, _ = sklearn_metrics.roc_curve(y, s, drop_intermediate=False)
    torch.testing.assert_close(fpr, torch.as_tensor(sk_fpr, dtype=torch.float64))
    torch.testing.assert_close(tpr, torch.as_tensor(sk_tpr, dtype=torch.float64))


def test_metrics_extremes_and_shapes():
    labels = torch.tensor([[False, True], [True, False]])
    perfect = labels.float()
    assert detection_metrics(perfect, labels)["auc"] == 1.0
    assert detection_metrics(-perfect, labels)["auc"] == 0.0
    assert detection_metrics(torch.zeros(2, 2), labels)["auc"] == 0.5  # all tied
    assert detection_metrics(torch.zeros(2, 2), labels)["ap"] == 0.5  # = positive rate
    assert detection_metrics(perfect, labels.int())["f1"] == 1.0


def test_metrics_bad_input():
    with pytest.raises(ValueError, match="same number of elements"):
        roc_auc(torch.zeros(3), torch.zeros(4, dtype=torch.bool))
    with pytest.raises(ValueError, match="both positive and negative"):
        roc_auc(torch.rand(4), torch.zeros(4, dtype=torch.bool))
    with pytest.raises(ValueError, match="NaN"):
        roc_auc(torch.tensor([0.0, float("nan")]), torch.tensor([True, False]))
    with pytest.raises(ValueError, match="boolean"):
        roc_auc(torch.rand(2), torch.tensor([0, 2]))


def test_evaluate_influence_detection():
    scores, labels = random_case(0, n=60)
    td = TensorDict(
        cai_score=scores.reshape(6, 10, 1),
        contact=labels.reshape(6, 10, 1) & (scores.reshape(6, 10, 1) > 1),
        next=TensorDict(control=labels.reshape(6, 10, 1), batch_size=[6, 10]),
        batch_size=[6, 10],
    )
    result = evaluate_influence_detection(td, {"cai": "cai_score", "contacts": "contact"})
    assert result["cai"]["auc"] == pytest.approx(sklearn_metrics.roc_auc_score(labels, scores))
    assert result["contacts"]["n"] == 60
    assert set(evaluate_influence_detection(td, ["cai_score"])) == {"cai_score"}
    mask = torch.arange(60).reshape(6, 10, 1) < 30
    td["valid"] = mask
    masked = evaluate_influence_detection(td, ["cai_score"], mask_key="valid")["cai_score"]
    assert masked["n"] == 30
    with pytest.raises(KeyError, match="not found"):
        evaluate_influence_detection(td, ["nope"])
    td["wide"] = torch.zeros(6, 10, 3)
    with pytest.raises(ValueError, match="one value per transition"):
        evaluate_influence_detection(td, ["wide"])


def test_scripted_policy_phases():
    policy = FetchPickAndPlacePolicy(noise_std=0.0, random_prob=0.0)
    obs = torch.zeros(4, 25)
    obs[:, 9:11] = 0.05  # fingers open
    obs[0, 3:6] = torch.tensor([0.2, 0.0, 0.0])  # far: go towards the hover point, open
    obs[1, 3:6] = torch.tensor([0.0, 0.0, -0.05])  # above the block: descend
    obs[2, 3:6] = torch.tensor([0.0, 0.0, 0.0])  # at the block: close
    obs[3, 9:11] = 0.025  # fingers closed on the block: carry to the goal
    goal = torch.tensor([0.0, 0.0, 0.3]).expand(4, 3)
    action = policy(TensorDict(observation=obs, desired_goal=goal, batch_size=[4]))["action"]
    assert action[0, 0] == 1 and action[0, 3] == 1
    assert action[1, 2] == -0.75 and action[1, 3] == 1
    assert (action[2, :3] == 0).all() and action[2, 3] == -1
    assert action[3, 2] == 1 and action[3, 3] == -1
    retreating = FetchPickAndPlacePolicy(noise_std=0.0, random_prob=0.0, retreat_step=10)
    td = TensorDict(
        observation=obs,
        desired_goal=goal,
        step_count=torch.tensor([[0], [9], [10], [30]]),
        batch_size=[4],
    )
    retreat_action = retreating(td)["action"]
    torch.testing.assert_close(retreat_action[:2], action[:2])  # before the retreat step
    assert (retreat_action[2:] == torch.tensor([0.0, 0.0, 1.0, 1.0])).all()  # open, move up
    noisy = FetchPickAndPlacePolicy(generator=torch.Generator().manual_seed(0))
    noisy_action = noisy(TensorDict(observation=obs, desired_goal=goal, batch_size=[4]))["action"]
    assert noisy_action.abs().max() <= 1 and not torch.equal(noisy_action, action)
    with pytest.raises(ValueError, match="25-d Fetch observation"):
        policy(TensorDict(observation=torch.zeros(2, 3), desired_goal=goal[:2], batch_size=[2]))


def test_split_episodes():
    data = TensorDict(x=torch.arange(10).reshape(10, 1).expand(10, 4), batch_size=[10, 4])
    train, test = split_episodes(data, held_out_fraction=0.3, seed=1)
    assert train.batch_size == (7, 4) and test.batch_size == (3, 4)
    ids = torch.cat([train["x"][:, 0], test["x"][:, 0]]).sort().values
    assert torch.equal(ids, torch.arange(10))  # a partition of the episodes
    again, _ = split_episodes(data, held_out_fraction=0.3, seed=1)
    assert torch.equal(again["x"], train["x"])
    with pytest.raises(ValueError, match="held_out_fraction"):
        split_episodes(data, held_out_fraction=1.0)
    with pytest.raises(ValueError, match="at least 2 episodes"):
        split_episodes(data[:1])


def test_fetch_detection_data():
    data = make_fetch_detection_data(
        num_random_episodes=1, num_scripted_episodes=2, max_steps=25, seed=0
    )
    assert data.batch_size == (3, 25)
    assert data["next", "control"].shape == (3, 25, 1)
    assert data["next", "contact"].dtype == torch.bool
    assert data["scripted"][:, :, 0].tolist() == [[False] * 25, [True] * 25, [True] * 25]
    # the scripted episodes interact with the block; the first step never does
    assert data["next", "control"][1:].float().mean() > 0.2
    assert not data["next", "control"][:, 0].any()
    # deterministic given the seed
    again = make_fetch_detection_data(
        num_random_episodes=1, num_scripted_episodes=2, max_steps=25, seed=0
    )
    assert torch.equal(again["action"], data["action"])
    assert torch.equal(again["next", "observation"], data["next", "observation"])


def test_collect_episodes_batched_env():
    env = make_env("FetchPush", max_episode_steps=4)
    data = collect_episodes(env, None, num_episodes=3, max_steps=4)
    assert data.batch_size == (3, 4)
    assert data["next", "truncated"][:, -1].all()
    with pytest.raises(ValueError, match="num_episodes"):
        collect_episodes(env, None, num_episodes=0, max_steps=4)
    env.close()


def test_slide1d_detection_data():
    pytest.importorskip("torchrl_oc.envs.slide1d")
    data = make_slide1d_detection_data(num_episodes=10, batch_size=4, seed=0)
    assert data.batch_size[0] == 10
    assert data["achieved_goal"].shape[-1] == 1
    assert data["next", "control"].dtype == torch.bool
    assert data["next", "control"].any() and not data["next", "control"].all()


def test_benchmark_script_runs(tmp_path):
    """A tiny run of benchmarks/influence_detection.py (as a user runs it) writes JSON and PNG."""
    path = Path(__file__).parents[2] / "benchmarks" / "influence_detection.py"
    argv = ["--env", "Slide1D", "--episodes", "20", "--epochs", "1", "--num-samples", "8",
            "--output-dir", str(tmp_path), "--no-progress"]  # fmt: skip
    proc = subprocess.run(
        [sys.executable, str(path), *argv],
        capture_output=True,
        text=True,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads((tmp_path / "influence_detection.json").read_text())
    metrics = out["envs"]["Slide1D"]["metrics"]
    assert set(metrics) == {"cai", "cai_bf16", "entropy", "contacts"}
    assert 0.0 <= metrics["cai"]["auc"] <= 1.0
    # same candidate actions in bf16: scores close to fp32
    assert out["envs"]["Slide1D"]["bf16_vs_fp32_score_abs_error"]["mean"] < 0.05
    assert out["envs"]["Slide1D"]["data"]["episodes"] == 20
    assert (tmp_path / "influence_detection.png").stat().st_size > 0
