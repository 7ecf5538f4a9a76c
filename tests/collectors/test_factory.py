"""make_collector without Ray: the local kind's batches and the bad-input errors."""

from __future__ import annotations

import sys

import pytest
import torch
from collector_helpers import FETCH_STEPS, SMORL_STEPS, fetch_env_fn, keys_and_shapes, smorl_setup
from tensordict.nn import TensorDictModule

from torchrl_oc.cai import CausalActionExploration
from torchrl_oc.collectors import RAY_INSTALL_HINT, check_collector, make_collector
from torchrl_oc.envs import make_env


@pytest.fixture(scope="module")
def fetch_env():
    env = make_env("FetchPush")
    yield env
    env.close()


def test_local_collects_one_row_per_env_for_both_policies():
    env_fn, actor = smorl_setup()
    collector = make_collector(
        "local", env_fn, actor, frames_per_batch=2 * SMORL_STEPS, total_frames=2 * SMORL_STEPS,
        num_workers=2, reset_at_each_iter=True, auto_register_policy_transforms=False,
    )  # fmt: skip
    (batch,) = list(collector)
    collector.shutdown()
    assert batch.shape == (2, SMORL_STEPS)
    assert {"slots", "goal", "action"} <= set(batch.keys())
    assert batch["next", "done"][:, -1].all()  # whole episodes per row
    assert keys_and_shapes(batch)[("goal", "where")][0] == (2, SMORL_STEPS, 2)


def test_bad_input_errors(fetch_env):
    linear = TensorDictModule(torch.nn.Linear(25, 4), ["observation"], ["action"])
    kw = dict(frames_per_batch=2 * FETCH_STEPS, total_frames=2 * FETCH_STEPS)
    with pytest.raises(ValueError, match="num-workers must be an int >= 1, got 0"):
        make_collector("multi", fetch_env_fn(), linear, num_workers=0, **kw)
    with pytest.raises(
        ValueError, match="unknown --collector 'mpi'; choose one of auto, local, multi, ray"
    ):
        make_collector("mpi", fetch_env_fn(), linear, **kw)
    with pytest.raises(ValueError, match="not a multiple of --num-workers 3"):
        make_collector("multi", fetch_env_fn(), linear, num_workers=3, **kw)
    with pytest.raises(TypeError, match="picklable env constructor"):
        make_collector("multi", fetch_env, linear, num_workers=1, **kw)
    seeded = CausalActionExploration(
        linear, fetch_env.action_spec, fraction_active=0.0, generator=torch.Generator()
    )
    with pytest.raises(ValueError, match="torch.Generator objects .* generator=None"):
        make_collector("multi", fetch_env_fn(), seeded, num_workers=2, **kw)


def test_ray_without_ray_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    with pytest.raises(ImportError, match=r"pip install torchrl_oc\[distributed\]"):
        check_collector("ray", 2)
    assert "torchrl_oc[distributed]" in RAY_INSTALL_HINT


def test_unreachable_ray_address_is_a_clear_error(monkeypatch):
    pytest.importorskip("ray")
    import socket

    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    monkeypatch.setenv("RAY_ADDRESS", f"127.0.0.1:{port}")
    with pytest.raises(ConnectionError, match=f"RAY_ADDRESS='127.0.0.1:{port}'.*ray start --head"):
        check_collector("ray", 1)
    monkeypatch.setenv("RAY_ADDRESS", "head-without-port")
    with pytest.raises(ValueError, match="not a Ray address"):
        check_collector("ray", 1)
