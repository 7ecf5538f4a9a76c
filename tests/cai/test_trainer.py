"""Tests of torchrl_oc.cai.trainer.CAITrainer on real FetchPush episodes."""

from __future__ import annotations

import io

import pytest
import torch
from torchrl.data import LazyTensorStorage

from torchrl_oc.cai import CAIPrioritizedSampler, CAISchedule, CAIScorer, CAITrainer
from torchrl_oc.data import GoalReachedReward, HERReplayBuffer
from torchrl_oc.envs import make_env
from torchrl_oc.modules import GaussianTransitionModel
from torchrl_oc.objectives import TransitionModelLoss

STEPS = 50


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    # small-model training steps stall with two threads on a busy 2-core machine
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def episodes():
    env = make_env("FetchPush")
    env.set_seed(0)
    torch.manual_seed(0)
    data = [env.rollout(STEPS) for _ in range(6)]
    env.close()
    return data


def _trainer(env_spec, *, schedule, sampler=None, seed=0, **kwargs):
    torch.manual_seed(seed)
    model = GaussianTransitionModel(25, 4, 3, num_cells=32, depth=2)
    rb = HERReplayBuffer(
        GoalReachedReward(),
        storage=LazyTensorStorage(10 * STEPS),
        sampler=sampler,
        batch_size=16,
    )
    scorer = CAIScorer(model, env_spec, num_samples=8, seed=seed)
    return CAITrainer(
        TransitionModelLoss(model, target_scale=50.0),
        scorer,
        rb,
        schedule=schedule,
        batch_size=32,
        seed=seed,
        **kwargs,
    )


def _every_episode(warmup: int) -> CAISchedule:
    """A training call after every episode from ``warmup`` on, one step per new transition."""
    return CAISchedule(
        warmup_episodes=warmup, train_every=1, episode_len=STEPS, multiplier_initial=1, multiplier=1
    )


@pytest.fixture(scope="module")
def action_spec():
    env = make_env("FetchPush")
    spec = env.action_spec
    env.close()
    return spec


def test_steps_follow_the_schedule_and_scores_appear(episodes, action_spec):
    schedule = CAISchedule(
        warmup_episodes=2, train_every=2, episode_len=STEPS, multiplier_initial=2, multiplier=1
    )
    cai = _trainer(action_spec, schedule=schedule)
    steps_after = []
    for ep in episodes[:5]:
        cai.extend(ep)
        steps_after.append(cai.model_steps)
        if cai.model_steps == 0:  # untrained: zeros
            assert (cai.replay_buffer.storage[:]["cai_score"] == 0).all()
    # first call after episode 2: 2 episodes x 50 x 2; then every 2 episodes x 1
    assert steps_after == [0, 200, 200, 300, 300]
    assert [h["episode"] for h in cai.history] == [1, 3]
    assert [h["steps"] for h in cai.history] == [200, 100]
    stored = cai.replay_buffer.storage[:]
    assert (stored["cai_score"] != 0).all() and torch.isfinite(stored["cai_score"]).all()
    assert cai.history[0]["nll_last"] < cai.history[0]["nll_first"]  # the model learns


def test_rescore_copies_next_scores_within_episodes(episodes, action_spec):
    schedule = CAISchedule(
        warmup_episodes=3, train_every=10, episode_len=STEPS, multiplier_initial=0.1
    )
    cai = _trainer(action_spec, schedule=schedule)
    for ep in episodes[:3]:
        cai.extend(ep)
    stored = cai.replay_buffer.storage[:]
    score, next_score = stored["cai_score"], stored["next", "cai_score"]
    done = stored["next", "done"].reshape(-1)
    inside = ~done[:-1]
    assert torch.equal(next_score[:-1][inside], score[1:][inside])
    # at episode ends C(s_T) is scored from the final observation: finite and not copied
    assert torch.isfinite(next_score[done]).all()
    assert cai.history[0]["scored_states"] == 3 * STEPS + 3


def test_recent_share_of_model_batches(episodes, action_spec):
    schedule = CAISchedule(
        warmup_episodes=1,
        train_every=2,
        episode_len=STEPS,
        multiplier_initial=0.2,
        multiplier=0.2,
        p_recent=0.25,
        recent_from=0,
    )
    cai = _trainer(action_spec, schedule=schedule)
    for ep in episodes[:5]:
        cai.extend(ep)
    recent = torch.cat([i for i, _ in cai._recent])
    assert recent.numel() == 2 * STEPS  # the latest train_every episodes
    assert set(recent.tolist()) == set(range(3 * STEPS, 5 * STEPS))
    draws = torch.cat([cai._draw(400, 0.25) for _ in range(50)])
    tail = draws.reshape(50, 400)[:, 300:]
    assert torch.isin(tail, recent).all()  # the recent quarter
    share = torch.isin(draws, recent).float().mean()  # + uniform draws that land there
    assert abs(float(share) - (0.25 + 0.75 * 2 / 5)) < 0.03


def test_priorities_reach_the_sampler(episodes, action_spec):
    schedule = _every_episode(warmup=2)
    cai = _trainer(
        action_spec,
        schedule=schedule,
        sampler=CAIPrioritizedSampler(10 * STEPS),
        update_priorities=True,
    )
    for ep in episodes[:3]:
        cai.extend(ep)
    stored = cai.replay_buffer.storage[:]
    n = len(cai.replay_buffer)
    assert torch.allclose(cai.replay_buffer.sampler.scores[:n], stored["cai_score"].reshape(-1))


def _restore_into(b, a):
    """``b`` takes ``a``'s buffer and, through a file as a checkpoint goes, its state."""
    b.replay_buffer.extend(a.replay_buffer.storage[:].clone())
    buffer = io.BytesIO()
    torch.save(a.state_dict(), buffer)
    buffer.seek(0)
    b.load_state_dict(torch.load(buffer, weights_only=False))


def test_state_dict_resumes_identically(episodes, action_spec):
    schedule = _every_episode(warmup=1)
    a = _trainer(action_spec, schedule=schedule, seed=3)
    for ep in episodes[:2]:
        a.extend(ep)
    b = _trainer(action_spec, schedule=schedule, seed=4)  # other init and RNG
    _restore_into(b, a)
    a.train(20)
    b.train(20)
    for pa, pb in zip(a.loss_module.parameters(), b.loss_module.parameters()):
        assert torch.equal(pa, pb)
    assert (a.episodes, a.train_calls, a.model_steps) == (b.episodes, b.train_calls, b.model_steps)


def test_partial_rescores_touch_only_the_latest_episodes(episodes, action_spec):
    """rescore_latest_episodes=2, full_rescore_every=2: calls 1 and 3 full, call 2 partial."""
    schedule = _every_episode(warmup=2)
    cai = _trainer(
        action_spec,
        schedule=schedule,
        sampler=CAIPrioritizedSampler(10 * STEPS),
        update_priorities=True,
        rescore_latest_episodes=2,
        full_rescore_every=2,
    )
    full = _trainer(action_spec, schedule=schedule, sampler=CAIPrioritizedSampler(10 * STEPS))
    for ep in episodes[:2]:
        cai.extend(ep)
        full.extend(ep)
    first = cai.replay_buffer.storage[:]["cai_score"].clone()
    assert torch.equal(first, full.replay_buffer.storage[:]["cai_score"])  # call 1 is full
    cai.extend(episodes[2])  # call 2: only episodes 1 and 2 (indices 50-149) are rescored
    stored = cai.replay_buffer.storage[:]
    score, next_score = stored["cai_score"], stored["next", "cai_score"]
    assert torch.equal(score[:STEPS], first[:STEPS])  # episode 0 keeps its old scores
    assert not torch.equal(score[STEPS : 2 * STEPS], first[STEPS:])  # the model moved on
    # rescore(index) writes the scorer's values for exactly those indices
    rng = cai.scorer.generator.get_state()
    cai.rescore(torch.arange(STEPS, 3 * STEPS))
    cai.scorer.generator.set_state(rng)
    fresh = cai.scorer.score(stored["observation"][STEPS:])["cai_score"]
    stored = cai.replay_buffer.storage[:]
    score, next_score = stored["cai_score"], stored["next", "cai_score"]
    assert torch.equal(score[STEPS:], fresh) and torch.equal(score[:STEPS], first[:STEPS])
    inside = ~stored["next", "done"].reshape(-1)[STEPS:-1]
    assert torch.equal(next_score[STEPS:-1][inside], score[STEPS + 1 :][inside])
    assert cai.history[1]["rescored"] == 2 * STEPS and not cai.history[1]["rescore_full"]
    n = len(cai.replay_buffer)
    assert torch.allclose(cai.replay_buffer.sampler.scores[:n], score.reshape(-1))
    cai.extend(episodes[3])  # call 3: the whole buffer again
    assert cai.history[2]["rescored"] == 4 * STEPS and cai.history[2]["rescore_full"]


def test_partial_rescore_window_resumes(episodes, action_spec):
    schedule = CAISchedule(
        warmup_episodes=1, train_every=1, episode_len=STEPS, multiplier_initial=0.2, multiplier=0.2
    )
    kwargs = dict(schedule=schedule, rescore_latest_episodes=2, full_rescore_every=4)
    a = _trainer(action_spec, **kwargs)
    for ep in episodes[:3]:
        a.extend(ep)
    b = _trainer(action_spec, **kwargs)
    _restore_into(b, a)
    b.scorer.generator.set_state(a.scorer.generator.get_state())  # the example saves it apart
    assert torch.equal(torch.cat([i for i, _ in b._latest]), torch.arange(STEPS, 3 * STEPS))
    for cai in (a, b):
        cai.extend(episodes[3])
    assert torch.equal(
        a.replay_buffer.storage[:]["cai_score"], b.replay_buffer.storage[:]["cai_score"]
    )
    assert a.history[-1]["rescored"] == b.history[-1]["rescored"] == 2 * STEPS


def test_registers_as_trainer_hook(action_spec):
    from torchrl.collectors import Collector
    from torchrl.trainers import Trainer

    schedule = CAISchedule(
        warmup_episodes=1, train_every=1, episode_len=STEPS, multiplier_initial=0.2, multiplier=0.2
    )
    cai = _trainer(action_spec, schedule=schedule)
    env = make_env("FetchPush")
    collector = Collector(env, None, frames_per_batch=STEPS, total_frames=2 * STEPS)
    trainer = Trainer(
        collector=collector,
        total_frames=2 * STEPS,
        frame_skip=1,
        optim_steps_per_batch=1,
        loss_module=cai.loss_module,  # the trainer's own step trains the same model
        optimizer=cai.optimizer,
        progress_bar=False,
    )
    cai.register(trainer)
    trainer.train()
    assert cai.episodes == 2 and len(cai.replay_buffer) == 2 * STEPS
    assert cai.train_calls == 2  # once after each episode on this schedule
    collector.shutdown()


def test_bad_arguments(action_spec):
    model = GaussianTransitionModel(25, 4, 3, num_cells=8, depth=1)
    rb = HERReplayBuffer(GoalReachedReward(), storage=LazyTensorStorage(10))
    loss = TransitionModelLoss(model)
    with pytest.raises(TypeError, match="scorer must be a CAIScorer"):
        CAITrainer(loss, model, rb)
    with pytest.raises(ValueError, match="batch_size must be a positive int"):
        CAITrainer(loss, CAIScorer(model, action_spec), rb, batch_size=0)
    with pytest.raises(ValueError, match="rescore_latest_episodes must be a positive int"):
        CAITrainer(loss, CAIScorer(model, action_spec), rb, rescore_latest_episodes=0)
    with pytest.raises(ValueError, match="full_rescore_every=4 needs rescore_latest_episodes"):
        CAITrainer(loss, CAIScorer(model, action_spec), rb, full_rescore_every=4)


def _state(cai):
    return (
        {k: v.clone() for k, v in cai.loss_module.state_dict().items()},
        cai.optimizer.state_dict()["state"],
        cai.generator.get_state(),
        (cai.train_calls, cai.model_steps, len(cai.history)),
    )


def _same(a, b):
    weights_a, opt_a, rng_a, counts_a = a
    weights_b, opt_b, rng_b, counts_b = b
    assert all(torch.equal(weights_a[k], weights_b[k]) for k in weights_a)
    assert opt_a.keys() == opt_b.keys()
    for key in opt_a:
        assert all(torch.equal(opt_a[key][n], opt_b[key][n]) for n in opt_a[key])
    assert torch.equal(rng_a, rng_b) and counts_a == counts_b


def test_train_refuses_nan_data_and_restores_a_diverged_call(episodes, action_spec):
    schedule = CAISchedule(warmup_episodes=100, train_every=1, episode_len=STEPS)
    cai = _trainer(action_spec, schedule=schedule)
    for ep in episodes[:2]:
        cai.extend(ep)
    cai.train(5)
    before = _state(cai)
    bad = episodes[2].clone()
    bad["observation"][7, 3] = float("nan")
    cai.replay_buffer.extend(bad)  # past the trainer (CAIScorer refuses NaN observations)
    with pytest.raises(
        ValueError, match=r"'observation' holds NaN or inf values .*indices \[107\]"
    ):
        cai.train(5)
    _same(before, _state(cai))

    clean = _trainer(action_spec, schedule=schedule, lr=1e30)  # diverges at its second step
    for ep in episodes[:2]:
        clean.extend(ep)
    before, mode = _state(clean), clean.loss_module.training
    with pytest.raises(ValueError, match="loss became .* at step 2 of 5.* restored"):
        clean.train(5)
    _same(before, _state(clean))
    assert clean.loss_module.training == mode


def test_non_finite_scores_are_refused_before_storing(episodes, action_spec):
    schedule = CAISchedule(warmup_episodes=1, train_every=1, episode_len=STEPS)
    cai = _trainer(action_spec, schedule=schedule, sampler=CAIPrioritizedSampler(10 * STEPS))
    cai.update_priorities = True
    cai.extend(episodes[0])  # trains once
    with torch.no_grad():
        next(cai.scorer.parameters()).fill_(float("nan"))  # a diverged model
    stored, scores = len(cai.replay_buffer), cai.replay_buffer.sampler.scores
    with pytest.raises(ValueError, match="non-finite CAI scores.*Nothing was stored"):
        cai.extend(episodes[1])
    assert len(cai.replay_buffer) == stored
    assert torch.equal(cai.replay_buffer.sampler.scores, scores)
