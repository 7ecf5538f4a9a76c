"""Tests of the Fetch task wrappers (torchrl_oc/envs/fetch.py)."""

import numpy as np
import pytest
import torch
from torchrl.envs import ParallelEnv, SerialEnv
from torchrl.envs.utils import check_env_specs

from torchrl_oc.envs import make_env
from torchrl_oc.envs.fetch import FETCH_ENTITY_SLICES, FETCH_TASKS


def make_pick_and_place():
    return make_env("FetchPickAndPlace")


@pytest.mark.parametrize("name", list(FETCH_TASKS))
def test_specs_and_shapes(name):
    env = make_env(name, max_episode_steps=10)
    check_env_specs(env)
    td = env.rollout(12, break_when_any_done=False)
    assert td["next", "observation"].shape == (12, 10 if name == "FetchReach" else 25)
    assert td["next", "observation"].dtype == torch.float32
    assert td["next", "is_success"].shape == (12, 1)
    assert td["next", "is_success"].dtype == torch.bool
    assert td["next", "truncated"][9].all() and not td["next", "truncated"][8].any()
    assert td["next", "step_count"][9].item() == 10
    env.close()


def test_observation_layout_matches_entities():
    env = make_env("FetchPickAndPlace")
    td = env.reset()
    obs = td["observation"]
    assert obs.shape == (25,)
    assert max(s.stop for s in FETCH_ENTITY_SLICES.values()) == 25
    # achieved_goal is the object position; relative position is object - gripper
    torch.testing.assert_close(obs[FETCH_ENTITY_SLICES["object"]], td["achieved_goal"])
    torch.testing.assert_close(
        obs[FETCH_ENTITY_SLICES["object_rel_pos"]],
        obs[FETCH_ENTITY_SLICES["object"]] - obs[FETCH_ENTITY_SLICES["gripper"]],
    )
    env.close()


def test_pixels():
    env = make_env("FetchPush", from_pixels=True, image_size=32)
    check_env_specs(env)
    td = env.rollout(3)
    assert td["pixels"].shape == (3, 32, 32, 3)
    assert td["pixels"].dtype == torch.uint8
    assert td["pixels"].float().std() > 5  # a real image, not a blank buffer
    assert "observation" in td.keys()
    env.close()


def test_seeding_is_reproducible():
    def run():
        env = make_env("FetchPickAndPlace")
        env.set_seed(3)
        torch.manual_seed(3)
        td = env.rollout(5)
        env.close()
        return td

    a, b = run(), run()
    torch.testing.assert_close(a["observation"], b["observation"])
    torch.testing.assert_close(a["desired_goal"], b["desired_goal"])
    torch.testing.assert_close(a["action"], b["action"])


def test_batched_envs():
    serial = SerialEnv(2, make_pick_and_place)
    check_env_specs(serial)
    assert serial.rollout(3).batch_size == (2, 3)
    serial.close()
    parallel = ParallelEnv(2, make_pick_and_place)
    check_env_specs(parallel)
    assert parallel.rollout(3)["next", "is_success"].shape == (2, 3, 1)
    parallel.close()


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"image_size": 0, "from_pixels": True}, "image_size"),
        ({"max_episode_steps": 0}, "max_episode_steps"),
        ({"pixels_only": True}, "from_pixels"),
        ({"from_pixels": True, "camera": "nope"}, "Unknown camera"),
        ({"control_kwargs": {"tol": 1.0}}, "control_labels"),
    ],
)
def test_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_env("FetchPush", **kwargs)


def test_rendering_without_gl_backend_says_what_to_do(monkeypatch):
    monkeypatch.setenv("MUJOCO_GL", "no-such-backend")
    with pytest.raises(RuntimeError, match="MUJOCO_GL"):
        make_env("FetchPush", from_pixels=True)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        # used to fail deep inside mujoco without naming image_size
        ({"image_size": 64.5, "from_pixels": True}, r"image_size must be an int, got 64\.5"),
        ({"image_size": "64", "from_pixels": True}, "image_size must be an int"),
        ({"image_size": True, "from_pixels": True}, "image_size must be an int"),
        ({"max_episode_steps": 10.0}, "max_episode_steps must be an int"),
        ({"from_pixels": True, "camera": 3}, "camera must be the name"),
    ],
)
def test_bad_argument_types(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_env("FetchPush", **kwargs)


def _sim_state(env):
    data = env._env.unwrapped.data
    return data.qpos.copy(), data.qvel.copy(), data.mocap_pos.copy(), data.time


@pytest.mark.parametrize("name", ["FetchPickAndPlace", "FetchReach"])
@pytest.mark.parametrize(
    "bad, match",
    [
        ([float("nan"), 0.0, 0.0, 0.0], r"Non-finite action in 'action': 1 of 4 .*\[0\]=nan"),
        ([0.0, 0.0, float("inf"), float("-inf")], r"2 of 4 .*\[2\]=inf, \[3\]=-inf"),
    ],
)
def test_non_finite_action_raises_before_the_simulator(name, bad, match):
    # used to make MuJoCo reset its physics mid-episode (the object jumped to its default pose)
    envs = [make_env(name, max_episode_steps=10) for _ in range(2)]
    for env in envs:
        env.set_seed(5)
        td = env.reset()
        td["action"] = torch.full((4,), 0.5)
        env.step(td)
    env, twin = envs
    before = _sim_state(env)
    td["action"] = torch.tensor(bad)
    with pytest.raises(ValueError, match=match):
        env.step(td)
    for got, want in zip(_sim_state(env), before):
        np.testing.assert_array_equal(got, want)
    # the env is usable: the next finite step is exactly the one of an env without the bad one
    td["action"] = torch.full((4,), -0.3)
    got, want = env.step(td.clone())["next"], twin.step(td.clone())["next"]
    assert got["step_count"].item() == 2
    for key in ("observation", "achieved_goal", "desired_goal", "reward"):
        torch.testing.assert_close(got[key], want[key], rtol=0, atol=0)
    for e in envs:
        e.close()


def test_non_finite_action_with_control_labels():
    env = make_env("FetchPush", control_labels=True)
    td = env.reset()
    before = _sim_state(env)
    td["action"] = torch.tensor([0.0, float("nan"), 0.0, 0.0])
    with pytest.raises(ValueError, match=r"Non-finite action in 'action'.*\[1\]=nan"):
        env.step(td)
    for got, want in zip(_sim_state(env), before):
        np.testing.assert_array_equal(got, want)
    env.close()
