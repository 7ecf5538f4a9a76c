"""CAICallDiagnostics: held-out checks after a CAI model call, leaving the run untouched."""

from __future__ import annotations

import pytest
import torch
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from torchrl_oc.cai import (
    CALL_COLUMNS,
    CAICallDiagnostics,
    CAISchedule,
    CAIScorer,
    CAITrainer,
    load_or_make_held_out,
)
from torchrl_oc.data import GoalReachedReward, HERReplayBuffer
from torchrl_oc.envs import make_env
from torchrl_oc.modules import GaussianTransitionModel
from torchrl_oc.objectives import TransitionModelLoss


@pytest.fixture(scope="module")
def held_out(tmp_path_factory):
    path = tmp_path_factory.mktemp("held_out") / "held_out.pt"
    rng = torch.get_rng_state()
    data = load_or_make_held_out(path, "FetchPush", episodes=1, max_steps=50)
    assert torch.equal(torch.get_rng_state(), rng)  # making it draws nothing from the run's RNG
    return path, data


def test_held_out_set_is_cached_and_checked(held_out):
    path, data = held_out
    assert data.batch_size == (100,) and data["scripted"].sum() == 50
    again = load_or_make_held_out(path, "FetchPush", episodes=1, max_steps=50)
    assert torch.equal(again["next", "control"], data["next", "control"])
    with pytest.raises(ValueError, match="made with .* delete it"):
        load_or_make_held_out(path, "FetchPush", episodes=2, max_steps=50)


def _trainer(env):
    torch.manual_seed(0)
    model = GaussianTransitionModel(25, 4, 3, num_cells=32, depth=2)
    loss = TransitionModelLoss(model, target_scale=50.0)
    rb = HERReplayBuffer(GoalReachedReward(), storage=LazyTensorStorage(1000))
    scorer = CAIScorer(model, env.action_spec, num_samples=8, seed=0)
    cai = CAITrainer(
        loss, scorer, rb, schedule=CAISchedule(warmup_episodes=2, train_every=1), batch_size=16
    )
    return model, loss, cai


def test_a_row_per_call_without_touching_the_run(held_out):
    _, data = held_out
    env = make_env("FetchPush")
    env.set_seed(0)
    model, loss, cai = _trainer(env)
    check = CAICallDiagnostics(data, model, loss, env.action_spec, num_samples=8)
    with pytest.raises(RuntimeError, match="no training call"):
        check(cai)
    for _ in range(2):
        cai.extend(env.rollout(50))
    env.close()
    weights = {k: v.clone() for k, v in loss.state_dict().items()}
    rngs = torch.get_rng_state(), cai.generator.get_state(), cai.scorer.generator.get_state()
    row = check(cai)
    assert list(row) == list(CALL_COLUMNS)
    assert row["episode"] == 1 and row["train_call"] == 1
    assert row["model_steps"] == cai.model_steps == row["steps"]
    assert 0 <= row["auc"] <= 1 and 0 < row["ap"] <= 1
    assert row["held_out_nll"] == row["held_out_nll"]  # finite
    assert row["buffer_episodes"] == 2
    # the same checks twice give the same row (the scorer is re-seeded at each call) ...
    again = check(cai)
    assert {k: v for k, v in again.items() if k != "diagnostics_s"} == {
        k: v for k, v in row.items() if k != "diagnostics_s"
    }
    # ... and the run's weights, modes and random streams are as they were
    assert all(torch.equal(v, loss.state_dict()[k]) for k, v in weights.items())
    assert not loss.training
    assert torch.equal(torch.get_rng_state(), rngs[0])
    assert torch.equal(cai.generator.get_state(), rngs[1])
    assert torch.equal(cai.scorer.generator.get_state(), rngs[2])


def test_object_moved_share_of_buffer_episodes(held_out):
    """Scripted FetchPush episodes move the block; random ones do not."""
    _, data = held_out
    env = make_env("FetchPush")
    model, loss, _ = _trainer(env)
    check = CAICallDiagnostics(data, model, loss, env.action_spec, num_samples=8)
    env.close()
    episodes = data.reshape(2, 50)  # one random, one scripted episode
    first = episodes["achieved_goal"][:, 0]
    last = episodes["next", "achieved_goal"][:, -1]
    expect = (torch.linalg.vector_norm(last - first, dim=-1) > 0.05).float()
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(100))
    rb.extend(data.select("achieved_goal", ("next", "achieved_goal"), ("next", "done")))
    assert check.object_moved(rb) == (2, float(expect.mean()))
    assert check.object_moved(rb, last_episodes=1) == (1, float(expect[1]))
