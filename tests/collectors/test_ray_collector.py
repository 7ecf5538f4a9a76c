"""The ray collector on a local 2-CPU cluster: batches as local, weight sync, CAI model versions.

One cluster (``ray.init(num_cpus=2, include_dashboard=False)``) serves the module, loopback only.
"""

from __future__ import annotations

import pytest
import torch
from collector_helpers import (
    FETCH_STEPS,
    SMORL_STEPS,
    TinyCAIAgent,
    fetch_env_fn,
    keys_and_shapes,
    smorl_setup,
)

from torchrl_oc.collectors import init_ray, make_collector, policy_digest

ray = pytest.importorskip("ray")

OPTIONS = dict(reset_at_each_iter=True, auto_register_policy_transforms=False)


@pytest.fixture(scope="module")
def cluster():
    if ray.is_initialized():
        ray.shutdown()
    init_ray(2)  # ray.init(num_cpus=2, include_dashboard=False)
    yield ray
    ray.shutdown()


# first: the module's CAI collector below holds both CPUs of the cluster until the module ends
@pytest.mark.slow  # two more Ray actors to start (about a minute on a busy 2-core host)
def test_smorl_policy_on_ray_has_the_local_keys_and_shapes(cluster):
    env_fn, actor = smorl_setup()
    kw = dict(frames_per_batch=2 * SMORL_STEPS, total_frames=2 * SMORL_STEPS, num_workers=2)
    batches = {}
    for kind in ("local", "ray"):
        collector = make_collector(kind, env_fn, actor, **kw, **OPTIONS)
        if kind == "ray":
            collector.update_policy_weights_()
            assert collector.worker_digests() == [policy_digest(actor)] * 2
        (batches[kind],) = list(collector)
        collector.shutdown()
    assert batches["ray"].shape == (2, SMORL_STEPS)
    assert keys_and_shapes(batches["ray"]) == keys_and_shapes(batches["local"])


@pytest.fixture(scope="module")
def cai(cluster):
    """A CAI-act agent and a 2-worker ray collector of FetchPush episodes."""
    env = fetch_env_fn()()
    agent = TinyCAIAgent(env)
    env.close()
    collector = make_collector(
        "ray", fetch_env_fn(), agent.policy, frames_per_batch=2 * FETCH_STEPS, total_frames=-1,
        num_workers=2, versioned={agent.model: lambda: agent.cai.train_calls}, **OPTIONS,
    )  # fmt: skip
    collector.set_seed(0)
    collector.update_policy_weights_()
    yield agent, collector, iter(collector)
    collector.shutdown()


def test_ray_batches_have_the_local_keys_and_shapes(cai):
    agent, _, batches = cai
    batch = next(batches)
    local = make_collector(
        "local", fetch_env_fn(), agent.policy, frames_per_batch=2 * FETCH_STEPS,
        total_frames=2 * FETCH_STEPS, num_workers=2, **OPTIONS,
    )  # fmt: skip
    (expected,) = list(local)
    local.shutdown()
    assert batch.shape == expected.shape == (2, FETCH_STEPS)
    assert keys_and_shapes(batch) == keys_and_shapes(expected)
    # each worker explored with its own seed: different actions from the same untrained policy
    assert not torch.equal(batch["action"][0], batch["action"][1])


def test_worker_weights_equal_the_learners_after_an_update(cai):
    agent, collector, batches = cai
    before = policy_digest(agent.policy)
    agent.learn(next(batches))
    learner = policy_digest(agent.policy)
    assert learner != before
    assert collector.worker_digests() == [before, before]  # not sent yet
    collector.update_policy_weights_()
    assert collector.worker_digests() == [learner, learner]
    # a checkpoint loaded into the learner reaches the workers with the next update
    state = {k: v.clone() for k, v in agent.policy.state_dict().items()}
    agent.learn(next(batches))
    agent.policy.load_state_dict(state)
    collector.update_policy_weights_()
    assert collector.worker_digests() == [learner, learner]


def test_cai_model_reaches_the_workers_after_a_training_call_only(cai):
    agent, collector, batches = cai
    key = ("scorer", "models", "model")
    collector.update_policy_weights_()
    assert collector.worker_digests(key) == [policy_digest(agent.model)] * 2
    for _ in range(2):  # batches without a model training call: the model is not sent
        batch = next(batches)
        agent.rb.extend(batch.reshape(-1))
        agent.learn(batch)
        collector.update_policy_weights_()
        assert collector.last_update["versioned_sent"] == []
        assert collector.worker_digests() == [policy_digest(agent.policy)] * 2
    small = collector.last_update["bytes"]
    old = policy_digest(agent.model)
    agent.cai.train(3)  # a training call: version 1
    new = policy_digest(agent.model)
    assert new != old and collector.worker_digests(key) == [old, old]
    agent.learn(next(batches))
    collector.update_policy_weights_()
    assert collector.last_update["versioned_sent"] == ["scorer.models.model"]
    assert collector.last_update["bytes"] > small
    assert collector.worker_digests(key) == [new, new]
    assert collector.worker_digests() == [policy_digest(agent.policy)] * 2


def test_exploration_seeds_differ_per_worker(cai):
    _, collector, _ = cai
    collector.set_seed(7)
    seeds = collector.exploration_seeds()
    assert len(set(seeds)) == 2 and seeds[0] == 7


def test_more_workers_than_cluster_cpus_is_a_clear_error(cluster):
    env_fn, actor = smorl_setup()
    with pytest.raises(ValueError, match="needs 3 CPUs, but the Ray cluster has 2"):
        make_collector("ray", env_fn, actor, frames_per_batch=30, total_frames=30, num_workers=3)
