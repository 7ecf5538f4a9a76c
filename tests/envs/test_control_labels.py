"""Tests of the counterfactual control labels (torchrl_oc/envs/control_labels.py)."""

import gymnasium as gym
import gymnasium_robotics
import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from torchrl_oc.cai.scripted_policies import FetchPickAndPlacePolicy
from torchrl_oc.envs import make_env
from torchrl_oc.envs.control_labels import CounterfactualControlWrapper
from torchrl_oc.envs.fetch_rot_table import FetchRotTableEnv

gym.register_envs(gymnasium_robotics)


def scripted_action(policy, obs):
    td = TensorDict(
        observation=torch.as_tensor(obs["observation"], dtype=torch.float32),
        desired_goal=torch.as_tensor(obs["desired_goal"], dtype=torch.float32),
    )
    return policy(td)["action"].numpy().astype(np.float64)


def run_scripted(env, steps, seed=0):
    """Noise-free pick-and-place; returns per-step (distance gripper-object, info)."""
    policy = FetchPickAndPlacePolicy(noise_std=0.0, random_prob=0.0)
    obs, info = env.reset(seed=seed)
    out = []
    for _ in range(steps):
        dist = float(np.linalg.norm(obs["observation"][6:9]))
        obs, _, _, _, info = env.step(scripted_action(policy, obs))
        out.append((dist, info))
    return out


def test_far_object_not_controlled():
    env = CounterfactualControlWrapper(gym.make("FetchPickAndPlace-v4"), gate_distance=None)
    _, info = env.reset(seed=0)
    assert info["control"] is False and info["contact"] is False
    for _ in range(3):  # standing still, far from the block: no action reaches it
        _, _, _, _, info = env.step(np.zeros(4))
        assert info["control"] is False
        assert info["control_spread"] == 0.0
        assert info["contact"] is False
    env.close()


def test_grasp_gives_control_and_contact():
    env = CounterfactualControlWrapper(gym.make("FetchPickAndPlace-v4"), gate_distance=None)
    steps = run_scripted(env, 25)
    control = np.array([info["control"] for _, info in steps])
    contact = np.array([info["contact"] for _, info in steps])
    dist = np.array([d for d, _ in steps])
    assert not control[0]  # starts out of reach
    assert control.sum() >= 5  # grasping and lifting
    assert contact.sum() >= 3  # fingers on the block
    assert control[contact].all()  # touching the block means it can be moved
    # the gate distance (0.2 m) is conservative: controlled steps are much closer
    assert dist[control].max() < 0.12
    env.close()


def test_gate_gives_the_same_labels():
    labels = []
    for gate in (None, 0.2):
        env = CounterfactualControlWrapper(gym.make("FetchPickAndPlace-v4"), gate_distance=gate)
        labels.append([info["control"] for _, info in run_scripted(env, 20)])
        env.close()
    assert labels[0] == labels[1]


def test_pushing_gives_control():
    env = CounterfactualControlWrapper(gym.make("FetchPush-v4"))
    obs, _ = env.reset(seed=1)
    start = obs["achieved_goal"].copy()
    controls = []
    for _ in range(30):  # go to the side of the block at its height, then push through it
        grip, block = obs["observation"][0:3], obs["observation"][3:6]
        side = block - np.array([0.06, 0.0, 0.0])
        target = side if np.linalg.norm(grip - side) > 0.01 and not controls else block + 0.1
        target[2] = block[2]
        action = np.append(np.clip(15 * (target - grip), -1, 1), 0.0)
        obs, _, _, _, info = env.step(action)
        if np.linalg.norm(grip - side) <= 0.01 or controls:
            controls.append(info["control"])
    assert sum(controls) >= 3
    assert obs["achieved_goal"][0] - start[0] > 0.02  # the block was pushed along +x
    env.close()


def test_real_step_is_exactly_restored():
    """After the counterfactual steps, the real step equals an unwrapped copy's step."""
    wrapped = CounterfactualControlWrapper(gym.make("FetchPickAndPlace-v4"), gate_distance=None)
    plain = gym.make("FetchPickAndPlace-v4")
    policy = FetchPickAndPlacePolicy(generator=torch.Generator().manual_seed(0))
    obs_w, _ = wrapped.reset(seed=5)
    obs_p, _ = plain.reset(seed=5)
    n_control = 0
    for _ in range(25):
        action = scripted_action(policy, obs_p)
        obs_w, rew_w, _, _, info = wrapped.step(action)
        obs_p, rew_p, _, _, _ = plain.step(action)
        n_control += info["control"]
        for key in ("observation", "achieved_goal", "desired_goal"):
            np.testing.assert_array_equal(obs_w[key], obs_p[key])
        assert rew_w == rew_p
    assert n_control > 0  # the counterfactual steps did move the block
    wrapped.close()
    plain.close()


def test_rotating_table_moves_block_without_control():
    env = CounterfactualControlWrapper(
        gym.wrappers.TimeLimit(FetchRotTableEnv(), 50), gate_distance=None
    )
    obs, _ = env.reset(seed=0)
    start = obs["achieved_goal"].copy()
    for _ in range(10):
        obs, _, _, _, info = env.step(np.zeros(4))
        assert info["control"] is False
    assert np.linalg.norm(obs["achieved_goal"] - start) > 1e-3  # the table carried the block
    env.close()


def test_counterfactual_action_sets():
    base = gym.make("FetchPush-v4")
    corners = CounterfactualControlWrapper(base, num_actions=16).counterfactual_actions
    assert corners.shape == (16, 4) and set(np.unique(corners)) == {-1.0, 1.0}
    assert len({tuple(c) for c in corners}) == 16
    more = CounterfactualControlWrapper(base, num_actions=20).counterfactual_actions
    np.testing.assert_array_equal(more[:16], corners)
    rand = CounterfactualControlWrapper(base, num_actions=5, action_set="random", seed=3)
    rand2 = CounterfactualControlWrapper(base, num_actions=5, action_set="random", seed=3)
    np.testing.assert_array_equal(rand.counterfactual_actions, rand2.counterfactual_actions)
    assert np.abs(rand.counterfactual_actions).max() <= 1.0
    base.close()


def test_bad_arguments():
    base = gym.make("FetchPush-v4")
    with pytest.raises(ValueError, match="no site named 'block'"):
        CounterfactualControlWrapper(base, object_site="block")
    with pytest.raises(ValueError, match="num_actions"):
        CounterfactualControlWrapper(base, num_actions=0)
    with pytest.raises(ValueError, match="action_set"):
        CounterfactualControlWrapper(base, action_set="grid")
    with pytest.raises(ValueError, match="tol"):
        CounterfactualControlWrapper(base, tol=-1.0)
    with pytest.raises(TypeError, match="MuJoCo robot env"):
        CounterfactualControlWrapper(gym.make("CartPole-v1"))
    base.close()


def test_torchrl_env_writes_labels():
    env = make_env(
        "FetchPickAndPlace",
        control_labels=True,
        control_kwargs={"num_actions": 4},
        max_episode_steps=20,
    )
    check_env_specs(env)
    env.set_seed(0)
    td = env.rollout(20, FetchPickAndPlacePolicy(noise_std=0.0, random_prob=0.0))
    for key in (("next", "control"), ("next", "contact")):
        assert td[key].shape == (20, 1) and td[key].dtype == torch.bool
    assert td["next", "control"].any() and not td["next", "control"][0].any()
    env.close()
