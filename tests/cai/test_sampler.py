"""Tests for torchrl_oc.cai.sampler.CAIPrioritizedSampler."""

import json
import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import (
    LazyMemmapStorage,
    LazyTensorStorage,
    ListStorage,
    TensorDictReplayBuffer,
)

from torchrl_oc.cai.sampler import CAIPrioritizedSampler
from torchrl_oc.data import GoalReachedReward, HERReplayBuffer

Z = 3.72  # one-sided normal quantile of p = 1e-4


def _episodes(lengths, first_id=0, seed=0):
    """Flat transitions of consecutive episodes, with their id, step and a random score."""
    g = torch.Generator().manual_seed(seed)
    lengths = torch.as_tensor(lengths)
    n = int(lengths.sum())
    episode = torch.repeat_interleave(torch.arange(len(lengths)) + first_id, lengths)
    step = torch.cat([torch.arange(int(k)) for k in lengths])
    done = torch.zeros(n, 1, dtype=torch.bool)
    done[torch.cumsum(lengths, 0) - 1] = True
    ag = torch.randn(n, 3, generator=g)
    return TensorDict(
        {
            "episode": episode,
            "step": step,
            "score": torch.rand(n, generator=g) * 2,  # CAI scores are divergences (>= 0)
            "observation": torch.randn(n, 2, generator=g),
            "achieved_goal": ag,
            "desired_goal": torch.zeros(n, 3),
            "next": {
                "done": done,
                "achieved_goal": ag + 0.01,
                "desired_goal": torch.zeros(n, 3),
                "reward": -torch.ones(n, 1),
            },
        },
        [n],
    )


def _expected_probs(episode_ids, slot_scores):
    """1/rank priorities computed from what is stored: ids and scores per storage slot."""
    ids = torch.unique(episode_ids)
    totals = torch.stack([slot_scores[episode_ids == i].double().sum() for i in ids])
    order = torch.argsort(totals, descending=True, stable=True)
    rank = torch.empty_like(order)
    rank[order] = torch.arange(1, len(ids) + 1)
    p = 1.0 / rank.double()
    return ids, p / p.sum()


def _check_frequencies(sampled_ids, ids, probs):
    n = len(sampled_ids)
    counts = torch.stack([(sampled_ids == i).sum() for i in ids]).double()
    assert int(counts.sum()) == n, "samples from episodes that are not stored"
    expected = probs * n
    # per episode: within Z binomial standard deviations
    sd = (n * probs * (1 - probs)).sqrt()
    assert ((counts - expected).abs() <= Z * sd + 1).all(), (counts, expected)
    # chi-square over all episodes, against the Wilson-Hilferty quantile for p = 1e-4
    chi2 = float(((counts - expected) ** 2 / expected).sum())
    k = len(ids) - 1
    critical = k * (1 - 2 / (9 * k) + Z * math.sqrt(2 / (9 * k))) ** 3
    assert chi2 < critical, (chi2, critical)


def _rb(capacity, seed=0, storage_cls=LazyTensorStorage, **kw):
    return TensorDictReplayBuffer(
        storage=storage_cls(capacity),
        sampler=CAIPrioritizedSampler(capacity, **kw),
        generator=torch.Generator().manual_seed(seed),
    )


def _fill(rb, data, chunk=None):
    """Extend (in chunks not aligned with episodes) and send the scores of the written slots."""
    chunk = chunk or len(data)
    for start in range(0, len(data), chunk):
        part = data[start : start + chunk]
        index = rb.extend(part)
        rb.update_priority(index, part["score"])


def test_frequencies_match_inverse_rank():
    lengths = torch.randint(5, 40, (60,), generator=torch.Generator().manual_seed(1))
    data = _episodes(lengths, seed=1)
    rb = _rb(4000)
    _fill(rb, data)
    batch = rb.sample(200_000)
    ids, probs = _expected_probs(data["episode"], data["score"])
    _check_frequencies(batch["episode"], ids, probs)
    torch.testing.assert_close(rb.sampler.episode_priorities(rb.storage), probs)
    assert "priority_weight" not in batch.keys()  # no importance weights


def test_uniform_within_episode():
    data = _episodes([10, 40, 25], seed=2)
    rb = _rb(100)
    _fill(rb, data)
    batch = rb.sample(120_000)
    for ep, length in ((0, 10), (1, 40), (2, 25)):
        steps = batch["step"][batch["episode"] == ep]
        counts = torch.bincount(steps, minlength=length).double()
        assert len(counts) == length
        expected = len(steps) / length
        chi2 = float(((counts - expected) ** 2 / expected).sum())
        k = length - 1
        assert chi2 < k * (1 - 2 / (9 * k) + Z * math.sqrt(2 / (9 * k))) ** 3, (ep, chi2)


def test_frequencies_after_wraparound():
    capacity = 1000
    lengths = torch.randint(20, 61, (70,), generator=torch.Generator().manual_seed(3))
    data = _episodes(lengths, seed=3)  # ~2,800 steps: wraps the storage twice
    # episode 0 is the most influential by far; it is overwritten later
    data["score"][data["episode"] == 0] = 100.0
    rb = _rb(capacity, seed=1)
    first = data[: int(lengths[:5].sum())]
    _fill(rb, first)
    assert (rb.sample(2000)["episode"] == 0).float().mean() > 0.3  # rank 1 of 5

    rest = data[len(first) :]
    _fill(rb, rest[: len(rest) - 13], chunk=37)  # chunks cut episodes; the last one in progress
    storage = rb.storage
    assert storage._is_full
    stored = storage[:]
    slot_scores = stored["score"]  # each slot holds its transition's score: what we sent
    ids, probs = _expected_probs(stored["episode"], slot_scores)
    assert 0 not in ids.tolist()  # overwritten
    # the episode running through the end of the storage into slot 0 is one episode
    assert stored["episode"][0] == stored["episode"][-1]
    batch = rb.sample(200_000)
    _check_frequencies(batch["episode"], ids, probs)
    torch.testing.assert_close(
        rb.sampler.episode_priorities(storage).sort().values, probs.sort().values
    )


def test_new_writes_are_unscored_until_updated():
    data = _episodes([30] * 10, seed=4)
    data["score"] = torch.full_like(data["score"], 5.0)
    rb = _rb(300)
    _fill(rb, data)
    # overwrite episode 0's slots with a new episode: its old (high) score must not survive
    new = _episodes([30], first_id=10, seed=5)
    new["score"] = torch.full_like(new["score"], 0.1)
    index = rb.extend(new)
    assert torch.equal(rb.sampler.scores[index], torch.zeros(30))
    probs = rb.sampler.episode_priorities(rb.storage)
    assert probs[0] == probs.min()  # unscored: last rank
    rb.update_priority(index, torch.full((30,), 100.0))
    probs = rb.sampler.episode_priorities(rb.storage)
    assert probs[0] == probs.max()  # now the highest total


def test_incremental_update_matches_rebuild():
    lengths = torch.randint(3, 30, (80,), generator=torch.Generator().manual_seed(6))
    data = _episodes(lengths, seed=6)
    rb = _rb(2000)
    _fill(rb, data)
    rb.sample(10)  # builds the episode cache and the ranking
    g = torch.Generator().manual_seed(7)
    slot_scores = data["score"].clone()
    for _ in range(20):  # rescore random slots, with repeated indices among them
        index = torch.randint(len(data), (25,), generator=g)
        new = torch.randn(25, generator=g).abs()
        rb.update_priority(index, new)
        for i, v in zip(index.tolist(), new.tolist()):  # last value wins
            slot_scores[i] = v
    _, probs = _expected_probs(data["episode"], slot_scores)
    torch.testing.assert_close(rb.sampler.episode_priorities(rb.storage), probs)
    torch.testing.assert_close(rb.sampler.scores[: len(data)], slot_scores)
    # the same from a sampler that rebuilds everything from the stored scores
    fresh = CAIPrioritizedSampler(2000)
    fresh.load_state_dict(rb.sampler.state_dict())
    torch.testing.assert_close(fresh.episode_priorities(rb.storage), probs)


def test_scalar_and_shaped_priorities():
    data = _episodes([4, 4], seed=8)
    rb = _rb(8)
    index = rb.extend(data)
    rb.update_priority(index[:4], 2.0)
    rb.update_priority(index[4:].reshape(2, 2), torch.ones(4, 1))
    assert torch.equal(rb.sampler.scores, torch.tensor([2.0] * 4 + [1.0] * 4))


def test_works_under_her_buffer():
    capacity = 500
    sampler = CAIPrioritizedSampler(capacity)
    rb = HERReplayBuffer(
        GoalReachedReward(0.05),
        storage=LazyTensorStorage(capacity),
        sampler=sampler,
        batch_size=256,
        generator=torch.Generator().manual_seed(0),
    )
    g = torch.Generator().manual_seed(9)
    for k in range(30):  # 2 envs x 25 steps per extend: wraps the storage
        data = _episodes([25, 25], first_id=2 * k, seed=10 + k).reshape(2, 25)
        data["next", "truncated"] = torch.zeros(2, 25, 1, dtype=torch.bool)
        data["score"] = torch.rand(2, 25, generator=g) * (k % 7)
        index = rb.extend(data)
        rb.update_priority(index, data["score"])
    stored = rb.storage[:]
    ids, probs = _expected_probs(stored["episode"], stored["score"])
    assert len(ids) == capacity // 25
    sampled = torch.cat([rb.sample()["episode"] for _ in range(200)])
    _check_frequencies(sampled, ids, probs)
    batch = rb.sample()
    assert batch["desired_goal"].shape == (256, 3)  # HER relabelling ran on our indices


def test_state_dict_round_trip_same_next_batch():
    data = _episodes(torch.randint(5, 30, (40,), generator=torch.Generator().manual_seed(11)))
    rb = _rb(1500)
    _fill(rb, data, chunk=64)
    rb.sample(32)
    state = rb.state_dict()
    expected = rb.sample(256)["index"]

    rb2 = _rb(1500, seed=123)
    rb2.load_state_dict(state)
    assert torch.equal(rb2.sample(256)["index"], expected)

    # the sampler alone: same scores, same ranking, same draws with the same seed
    sampler = CAIPrioritizedSampler(1500)
    sampler.load_state_dict(rb.sampler.state_dict())
    sampler._rng, rb.sampler._rng = (
        torch.Generator().manual_seed(5),
        torch.Generator().manual_seed(5),
    )
    a, _ = sampler.sample(rb.storage, 100)
    b, _ = rb.sampler.sample(rb.storage, 100)
    assert torch.equal(a, b)


def test_dumps_loads_round_trip(tmp_path):
    data = _episodes(torch.randint(5, 30, (40,), generator=torch.Generator().manual_seed(12)))
    rb = TensorDictReplayBuffer(
        storage=LazyMemmapStorage(1500, scratch_dir=tmp_path / "scratch"),
        sampler=CAIPrioritizedSampler(1500),
        generator=torch.Generator().manual_seed(0),
    )
    _fill(rb, data, chunk=64)
    rb.sample(32)
    rb.dumps(tmp_path / "rb")
    assert (tmp_path / "rb" / "sampler" / "scores.memmap").exists()
    metadata = json.loads((tmp_path / "rb" / "sampler" / "sampler_metadata.json").read_text())
    assert metadata["_max_capacity"] == 1500 and metadata["end_key"] == ["next", "done"]
    expected = rb.sample(256)["index"]

    rb2 = TensorDictReplayBuffer(
        storage=LazyMemmapStorage(1500, scratch_dir=tmp_path / "scratch2"),
        sampler=CAIPrioritizedSampler(1500),
    )
    rb2.loads(tmp_path / "rb")
    assert torch.equal(rb2.sampler.scores, rb.sampler.scores)
    assert torch.equal(rb2.sample(256)["index"], expected)


def test_list_storage_and_custom_end_key():
    data = _episodes([6, 10, 4], seed=13)
    data["finished"] = data["next", "done"].squeeze(-1)
    rb = _rb(20, storage_cls=ListStorage, end_key="finished")
    for i in range(len(data)):
        index = rb.add(data[i])
        rb.update_priority(index, data["score"][i])
    ids, probs = _expected_probs(data["episode"], data["score"])
    torch.testing.assert_close(rb.sampler.episode_priorities(rb.storage), probs)


def test_empty_and_repr():
    rb = _rb(50)
    with pytest.raises(RuntimeError, match="empty storage"):
        rb.sample(4)
    _fill(rb, _episodes([10, 10]))
    rb.sample(4)
    assert "num_episodes=2" in repr(rb.sampler) and "max_capacity=50" in repr(rb.sampler)
    rb.empty()
    assert torch.equal(rb.sampler.scores, torch.zeros(50))
    with pytest.raises(RuntimeError, match="empty storage"):
        rb.sample(4)


def test_errors():
    for bad in (0, -3, 2.5, True, "10"):
        with pytest.raises(ValueError, match="max_capacity must be a positive int"):
            CAIPrioritizedSampler(bad)
    rb = _rb(50)
    index = rb.extend(_episodes([10, 10]))
    with pytest.raises(ValueError, match=r"priority has 3 elements.*index has 20"):
        rb.update_priority(index, torch.ones(3))
    scores_before = rb.sampler.scores
    bad = torch.ones(20)
    bad[5] = float("nan")
    with pytest.raises(ValueError, match="NaN or inf"):
        rb.update_priority(index, bad)
    assert torch.equal(rb.sampler.scores, scores_before)  # nothing half-written
    probs_before = rb.sampler.episode_priorities(rb.storage)
    bad[5] = -0.5
    with pytest.raises(ValueError, match=r"negative values \(down to -0.5\).*clamp_min"):
        rb.update_priority(index, bad)
    with pytest.raises(ValueError, match="NaN or inf"):
        rb.update_priority(index[:1], float("inf"))
    assert torch.equal(rb.sampler.scores, scores_before)
    assert torch.equal(rb.sampler.episode_priorities(rb.storage), probs_before)
    with pytest.raises(IndexError, match=r"out of range \[0, 50\)"):
        rb.update_priority(torch.tensor([3, 50]), torch.ones(2))
    with pytest.raises(ValueError, match="integer storage indices"):
        rb.update_priority(torch.tensor([0.5]), torch.ones(1))

    small = CAIPrioritizedSampler(10)
    with pytest.raises(ValueError, match=r"max_capacity=10.*CAIPrioritizedSampler\(50\)"):
        small.sample(rb.storage, 4)
    with pytest.raises(ValueError, match="max_capacity=50, this one 10"):
        small.load_state_dict(rb.sampler.state_dict())

    no_done = _rb(10)
    no_done.extend(TensorDict({"x": torch.arange(5)}, [5]))
    with pytest.raises(KeyError, match=r"episode-end key \('next', 'done'\)"):
        no_done.sample(2)


def test_ranking_cached_until_a_change():
    """Sort once per change, not per sample: the ranking object survives samples."""
    rb = _rb(400)
    _fill(rb, _episodes([20] * 20))
    rb.sample(8)
    order = rb.sampler._order
    rb.sample(8)
    assert rb.sampler._order is order
    rb.update_priority(torch.arange(20), torch.full((20,), 50.0))
    rb.sample(8)
    assert rb.sampler._order[0] == 0


@pytest.mark.parametrize("moved", [1, 3, 300])  # re-rank in place, or a full sort (300)
def test_rerank_with_ties_matches_full_sort(moved):
    """Equal totals rank by storage order, also after moving episodes in the cached ranking."""
    g = torch.Generator().manual_seed(14)
    data = _episodes([2] * 400, seed=14)
    data["score"] = torch.randint(0, 4, (800,), generator=g).float()  # many equal totals
    rb = _rb(800)
    _fill(rb, data)
    rb.sample(8)
    for _ in range(5):
        episodes = torch.randperm(400, generator=g)[:moved]
        index = torch.cat([2 * episodes, 2 * episodes + 1])
        rb.update_priority(index, torch.randint(0, 4, (len(index),), generator=g).float())
        rb.sample(8)
        fresh = CAIPrioritizedSampler(800)
        fresh.load_state_dict(rb.sampler.state_dict())
        fresh.episode_priorities(rb.storage)
        assert torch.equal(rb.sampler._order, fresh._order)
    _, probs = _expected_probs(data["episode"], rb.sampler.scores)
    torch.testing.assert_close(rb.sampler.episode_priorities(rb.storage), probs)
