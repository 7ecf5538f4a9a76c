"""Tests of FetchRotTable (torchrl_oc/envs/fetch_rot_table.py): gym env, then TorchRL env."""

import math

import mujoco
import numpy as np
import pytest
import torch
from torchrl.envs import ParallelEnv, SerialEnv
from torchrl.envs.utils import check_env_specs

from torchrl_oc.envs import make_env
from torchrl_oc.envs.fetch_rot_table import (
    FETCH_ROT_TABLE_ENTITY_SLICES,
    FetchRotTableEnv,
    make_fetch_rot_table_env,
)

QUARTER = math.pi / 4  # 45 degrees
ZERO = np.zeros(4, dtype=np.float32)


def make_rot_table():
    return make_env("FetchRotTable", max_episode_steps=10)


@pytest.fixture(scope="module")
def gym_env():
    env = FetchRotTableEnv()
    yield env
    env.close()


def _block_polar(env, pos):
    rel = np.asarray(pos[:2]) - env.table_center
    return math.atan2(rel[1], rel[0]), float(np.linalg.norm(rel))


def _unwrap_angle(delta):
    return (delta + math.pi) % (2 * math.pi) - math.pi


# ----------------------------------------------------------------------------- gym env


def test_schedule_function(gym_env):
    dt = gym_env.dt
    assert dt == pytest.approx(0.04)
    angles = np.array([gym_env.table_angle_at(k * dt) for k in range(51)])
    assert angles[0] == 0.0
    assert angles[20] == pytest.approx(QUARTER, abs=1e-12)
    assert angles[25] == pytest.approx(QUARTER, abs=1e-12)
    assert angles[50] == pytest.approx(2 * QUARTER, abs=1e-12)
    inc = np.diff(angles)
    k = np.arange(20)
    sine = QUARTER * math.sin(math.pi / 40) * np.sin(math.pi * (k + 0.5) / 20)
    np.testing.assert_allclose(inc[:20], sine, atol=1e-12)  # sine speed profile
    np.testing.assert_allclose(inc[25:45], sine, atol=1e-12)  # same in the second cycle
    np.testing.assert_allclose(inc[20:25], 0.0, atol=1e-12)  # 5 still steps


def test_table_follows_schedule_in_simulation(gym_env):
    obs, _ = gym_env.reset(seed=0)
    assert gym_env.data.time == 0.0 and gym_env.table_angle == 0.0
    np.testing.assert_allclose(obs["observation"][25:], [0.0, 1.0, 0.0, 0.0])
    angles, table_obs = [0.0], [obs["observation"][25:]]
    for _ in range(50):
        obs, *_ = gym_env.step(ZERO)
        angles.append(gym_env.table_angle)
        table_obs.append(obs["observation"][25:])
    angles, table_obs = np.array(angles), np.array(table_obs)
    scheduled = np.array([gym_env.table_angle_at(k * gym_env.dt) for k in range(51)])
    np.testing.assert_allclose(angles, scheduled, atol=1e-6)
    assert math.degrees(angles[25]) == pytest.approx(45.0, abs=1e-4)
    assert math.degrees(angles[50]) == pytest.approx(90.0, abs=1e-4)
    np.testing.assert_allclose(np.diff(angles)[20:25], 0.0, atol=1e-7)  # still steps 20..25
    # the 4 table dims: sin, cos, omega * dt, phase
    np.testing.assert_allclose(table_obs[:, 0], np.sin(angles), atol=1e-9)
    np.testing.assert_allclose(table_obs[:, 1], np.cos(angles), atol=1e-9)
    steps = np.arange(51)
    np.testing.assert_allclose(table_obs[:, 3], (steps % 25) / 25)
    speed = np.array([gym_env.table_speed_at(k * gym_env.dt) for k in range(51)])
    np.testing.assert_allclose(table_obs[:, 2], speed * gym_env.dt, atol=1e-12)
    assert (table_obs[(steps % 25 >= 1) & (steps % 25 <= 19), 2] > 1e-3).all()
    assert np.abs(table_obs[steps % 25 >= 20, 2]).max() < 1e-12  # still
    # omega * dt at mid-phase is the mid-phase increment (peak of the sine profile)
    assert table_obs[10, 2] == pytest.approx(np.diff(scheduled)[9:11].mean(), rel=5e-3)


def test_block_is_carried_by_the_table(gym_env):
    obs, _ = gym_env.reset(seed=1)
    start = obs["achieved_goal"].copy()
    angle0, radius0 = _block_polar(gym_env, start)
    assert radius0 > 0.05  # off the axis, so it really travels
    positions = [start]
    for _ in range(25):
        obs, *_ = gym_env.step(ZERO)  # the arm stays put, far above the block
        positions.append(obs["achieved_goal"].copy())
    angle1, radius1 = _block_polar(gym_env, positions[-1])
    assert math.degrees(_unwrap_angle(angle1 - angle0)) == pytest.approx(45.0, abs=1.0)
    assert radius1 == pytest.approx(radius0, abs=5e-3)
    assert positions[-1][2] == pytest.approx(start[2], abs=5e-3)  # still lying on the table
    travelled = np.linalg.norm(positions[20][:2] - start[:2])
    assert travelled > 0.7 * radius0  # the 45-degree chord is 2 r sin(22.5 deg) = 0.77 r
    # and it does not move while the table stands still (steps 20..25)
    np.testing.assert_allclose(positions[25], positions[20], atol=1e-3)


def test_state_restore_reproduces_table_and_block(gym_env):
    gym_env.reset(seed=2)
    rng = np.random.default_rng(0)
    for _ in range(7):  # mid-way through the moving phase, the arm in motion
        gym_env.step(rng.uniform(-1, 1, 4).astype(np.float32))
    model, data = gym_env.model, gym_env.data
    kind = mujoco.mjtState.mjSTATE_INTEGRATION
    state = np.empty(mujoco.mj_stateSize(model, kind))
    mujoco.mj_getState(model, data, state, kind)
    action = rng.uniform(-1, 1, 4).astype(np.float32)

    def counterfactual_step():
        unwrapped = gym_env.unwrapped
        unwrapped._set_action(action)
        unwrapped._mujoco_step(action)
        unwrapped._step_callback()
        site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "object0")
        mujoco.mj_forward(model, data)
        return gym_env.table_angle, data.site_xpos[site].copy(), data.time

    first = counterfactual_step()
    results = []
    for _ in range(2):
        # scramble the table and clock, then restore
        data.qpos[gym_env._table_qpos_adr] += 1.0
        data.time += 3.0
        mujoco.mj_setState(model, data, state, kind)
        mujoco.mj_forward(model, data)
        results.append(counterfactual_step())
    for angle, block, time in results:
        assert time == pytest.approx(first[2], abs=1e-12)
        assert angle == pytest.approx(first[0], abs=1e-9)
        assert angle == pytest.approx(gym_env.table_angle_at(8 * gym_env.dt), abs=1e-6)
        np.testing.assert_allclose(block, first[1], atol=5e-3)
    # two restores of the same state give bit-identical futures
    assert results[0][0] == results[1][0]
    np.testing.assert_array_equal(results[0][1], results[1][1])


def test_goals_and_starts_lie_on_the_round_table(gym_env):
    for seed in range(40):
        obs, _ = gym_env.reset(seed=seed)
        for point in (obs["desired_goal"], obs["achieved_goal"]):
            assert np.linalg.norm(point[:2] - gym_env.table_center) < gym_env.table_radius
        assert obs["desired_goal"][2] >= gym_env.height_offset - 1e-9
    # sparse reward and success as in FetchPickAndPlace
    obs, reward, terminated, truncated, info = gym_env.step(ZERO)
    assert reward in (-1.0, 0.0) and not terminated and not truncated
    assert info["is_success"] == float(reward == 0.0)


def test_bad_arguments_fail_clearly():
    with pytest.raises(ValueError, match="reward_type"):
        FetchRotTableEnv(reward_type="shaped")
    with pytest.raises(ValueError, match="table_radius"):
        FetchRotTableEnv(table_radius=0.0)
    with pytest.raises(ValueError, match="obj_range"):
        FetchRotTableEnv(obj_range=0.4)
    with pytest.raises(ValueError, match="moving_steps"):
        FetchRotTableEnv(moving_steps=0)
    with pytest.raises(ValueError, match="pixels_only"):
        make_fetch_rot_table_env(pixels_only=True)
    with pytest.raises(ValueError, match="max_episode_steps"):
        make_fetch_rot_table_env(max_episode_steps=0)


# --------------------------------------------------------------------------- TorchRL env


def test_specs_and_shapes():
    env = make_rot_table()
    check_env_specs(env)
    td = env.rollout(12, break_when_any_done=False)
    assert td["next", "observation"].shape == (12, 29)
    assert td["next", "observation"].dtype == torch.float32
    assert td["achieved_goal"].shape == td["desired_goal"].shape == (12, 3)
    for key in ("reward", "done", "terminated", "truncated", "is_success", "step_count"):
        assert td["next", key].shape == (12, 1), key
    assert td["next", "is_success"].dtype == torch.bool
    assert td["next", "truncated"][9].all() and not td["next", "truncated"][8].any()
    assert td["next", "step_count"][9].item() == 10
    # entity layout: the object slice is the achieved goal, the table slice its 4 dims
    assert max(s.stop for s in FETCH_ROT_TABLE_ENTITY_SLICES.values()) == 29
    obs = td["next", "observation"]
    torch.testing.assert_close(
        obs[:, FETCH_ROT_TABLE_ENTITY_SLICES["object"]], td["next", "achieved_goal"]
    )
    table = obs[:, FETCH_ROT_TABLE_ENTITY_SLICES["table"]]
    torch.testing.assert_close(table[:, 0] ** 2 + table[:, 1] ** 2, torch.ones(12))
    env.close()


def test_seeding_is_reproducible():
    def run(seed):
        env = make_env("FetchRotTable")
        env.set_seed(seed)
        torch.manual_seed(seed)
        td = env.rollout(5)
        env.close()
        return td

    a, b, c = run(3), run(3), run(4)
    torch.testing.assert_close(a["next", "observation"], b["next", "observation"])
    torch.testing.assert_close(a["desired_goal"], b["desired_goal"])
    assert not torch.allclose(a["desired_goal"], c["desired_goal"])


def test_batched_envs():
    serial = SerialEnv(2, make_rot_table)
    check_env_specs(serial)
    assert serial.rollout(3)["next", "observation"].shape == (2, 3, 29)
    serial.close()
    parallel = ParallelEnv(2, make_rot_table)
    check_env_specs(parallel)
    td = parallel.rollout(3)
    assert td["next", "observation"].shape == (2, 3, 29)
    assert td["next", "is_success"].shape == (2, 3, 1)
    parallel.close()


def test_pixels_show_the_turning_table():
    env = make_env("FetchRotTable", from_pixels=True, image_size=32)
    check_env_specs(env)
    td = env.rollout(3)
    assert td["pixels"].shape == (3, 32, 32, 3)
    assert td["pixels"].dtype == torch.uint8
    assert td["pixels"].float().std() > 5  # a real image, not a blank buffer
    assert td["next", "observation"].shape == (3, 29)
    env.close()


def test_control_labels_ignore_the_table_motion():
    # zero actions: the table moves the block, but the arm (11 cm above, >= 7 cm away) cannot
    env = make_env("FetchRotTable", control_labels=True, max_episode_steps=20)
    env.set_seed(1)
    td = env.rollout(20, lambda td: td.set("action", torch.zeros(4)))
    moved = (td["next", "achieved_goal"] - td["achieved_goal"]).norm(dim=-1)
    assert moved.sum() > 0.05
    assert not td["next", "control"].any()
    assert not td["next", "contact"].any()
    env.close()


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"table_radius": float("nan")}, "table_radius must be a finite number"),
        ({"table_radius": "0.38"}, "table_radius must be a finite number"),
        ({"rotation_deg": float("inf")}, "rotation_deg must be a finite number"),
        ({"moving_steps": 2.5}, "moving_steps must be an int"),
        ({"still_steps": -1}, "still_steps must be >= 0"),
        ({"p_air_goal": 1.5}, r"p_air_goal is a probability in \[0, 1\]"),
        ({"p_air_goal": float("nan")}, "p_air_goal must be a finite number"),
        ({"obj_range": -0.1}, "obj_range must be >= 0"),
        ({"target_range": 0.0}, "target_range must be > 0"),
        ({"distance_threshold": -0.05}, "distance_threshold must be > 0"),
    ],
)
def test_bad_numeric_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        FetchRotTableEnv(**kwargs)
    with pytest.raises(ValueError, match=match):
        make_fetch_rot_table_env(**kwargs)


def test_bad_image_size():
    with pytest.raises(ValueError, match=r"image_size must be an int, got 64\.5"):
        make_fetch_rot_table_env(from_pixels=True, image_size=64.5)


def test_non_finite_action_raises_before_the_simulator():
    env = make_rot_table()
    td = env.reset()
    data = env._env.unwrapped.data
    qpos, time = data.qpos.copy(), data.time
    td["action"] = torch.tensor([0.0, 0.0, float("nan"), 0.0])
    with pytest.raises(ValueError, match=r"Non-finite action in 'action'.*\[2\]=nan"):
        env.step(td)
    np.testing.assert_array_equal(data.qpos, qpos)
    assert data.time == time  # the table did not turn either
    td["action"] = torch.zeros(4)
    assert env.step(td)["next", "step_count"].item() == 1
    env.close()
