"""Tests of torchrl_oc.envs.multi_object_rearrange (MuJoCo, real simulation and rendering)."""

from __future__ import annotations

import functools

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import ParallelEnv, SerialEnv
from torchrl.envs.utils import check_env_specs

from torchrl_oc.envs import make_env
from torchrl_oc.envs._rearrange_scene import (
    HAND_HIGH,
    HAND_LOW,
    HAND_START_XY,
    PUCK_RADIUS,
    PUSH_STARTS,
    RIM_TOLERANCE,
    TABLE_CENTER,
    TOP_VIEW_CENTER,
    TOP_VIEW_EXTENT,
)
from torchrl_oc.envs.multi_object_rearrange import (
    MultiObjectRearrangeEnv,
    make_multi_object_rearrange_env,
    observation_slices,
)


def _project(xy: np.ndarray, size: int) -> np.ndarray:
    """(row, col) pixel centre of table point xy in the orthographic top view of size x size."""
    # image rows run along +x, columns along +y
    rel = (np.asarray(xy) - TOP_VIEW_CENTER) / TOP_VIEW_EXTENT + 0.5
    return rel * size - 0.5


def _steps(env, actions) -> list:
    """Step env with each action; return the list of "next" tensordicts."""
    out = []
    for a in actions:
        td = TensorDict({"action": torch.as_tensor(a, dtype=torch.float32)}, [])
        out.append(env.step(td)["next"])
    return out


@pytest.fixture(scope="module")
def pixel_env():
    env = MultiObjectRearrangeEnv(
        3, mode="push", from_pixels=True, segmentation=True, goal_pixels=True
    )
    yield env
    env.close()


class TestSpecs:
    @pytest.mark.parametrize("n_objects", [1, 4])
    def test_state_only(self, n_objects):
        env = MultiObjectRearrangeEnv(n_objects)
        check_env_specs(env, seed=0)
        td = env.rollout(4)
        n = n_objects
        assert td["observation"].shape == (4, 10 + 6 * n)
        assert td["observation"].dtype == torch.float32
        assert td["achieved_goal"].shape == (4, n, 2)
        assert td["desired_goal"].shape == (4, n, 2)
        assert td["objects"].batch_size == (4, n)
        assert td["objects", "position"].shape == (4, n, 2)
        assert td["next", "object_distance"].shape == (4, n)
        for key in ("done", "terminated", "truncated", "is_success"):
            assert td["next", key].shape == (4, 1) and td["next", key].dtype == torch.bool
        assert td["next", "reward"].shape == (4, 1)
        assert td["next", "reward"].dtype == torch.float32
        assert td["next", "step_count"].squeeze(-1).tolist() == [1, 2, 3, 4]
        assert td["step_count"].dtype == torch.int64
        assert "pixels" not in td.keys()
        # the observation holds the pucks' positions (layout of observation_slices)
        sl = observation_slices(n)
        obs_xy = td["next", "observation"][:, sl["objects_pos"]].reshape(4, n, 3)[..., :2]
        torch.testing.assert_close(obs_xy, td["next", "achieved_goal"])
        torch.testing.assert_close(
            td["next", "observation"][:, sl["gripper_pos"]][:, 2],
            torch.full((4,), 0.43),
            atol=0.015,
            rtol=0,
        )
        env.close()

    def test_with_pixels_segmentation_goal(self, pixel_env):
        check_env_specs(pixel_env, seed=0)
        td = pixel_env.rollout(3)
        assert td["pixels"].shape == (3, 64, 64, 3) and td["pixels"].dtype == torch.uint8
        assert td["goal_pixels"].shape == (3, 64, 64, 3)
        assert td["segmentation"].shape == (3, 64, 64)
        assert td["segmentation"].dtype == torch.int64
        assert td["goal_segmentation"].shape == (3, 64, 64)
        assert td["segmentation"].max() <= 4 and td["segmentation"].min() >= 0

    def test_image_size_and_full_actions(self):
        env = MultiObjectRearrangeEnv(
            2, action_mode="full", from_pixels=True, goal_pixels=False, image_size=(48, 80)
        )
        check_env_specs(env, seed=0)
        assert env.action_spec.shape == (4,)
        td = env.rollout(2)
        assert td["pixels"].shape == (2, 48, 80, 3)
        assert "goal_pixels" not in td.keys()
        env.close()

    def test_custom_keys(self):
        env = MultiObjectRearrangeEnv(
            2,
            control_labels=True,
            observation_key=("state", "vector"),
            objects_position_key="objects_xy",
            desired_goal_key=("goal", "xy"),
            is_success_key="solved",
            control_key=("labels", "control"),
        )
        check_env_specs(env, seed=0)
        td = env.rollout(2)
        assert td["state", "vector"].shape == (2, 22)
        assert td["objects_xy"].shape == (2, 2, 2)
        assert td["goal", "xy"].shape == (2, 2, 2)
        assert td["next", "solved"].shape == (2, 1)
        assert td["next", "labels", "control"].shape == (2, 2)
        assert "observation" not in td.keys() and "objects" not in td.keys()
        env.close()

    def test_reward_types(self):
        for reward_type in ("sum", "mean", "sparse"):
            env = MultiObjectRearrangeEnv(3, reward_type=reward_type)
            env.set_seed(3)
            td = env.rollout(2)
            d = td["next", "object_distance"]
            expected = {
                "sum": -d.sum(-1, keepdim=True),
                "mean": -d.mean(-1, keepdim=True),
                "sparse": -(~td["next", "is_success"]).float(),
            }[reward_type]
            torch.testing.assert_close(td["next", "reward"], expected)
            env.close()

    def test_make_env_registry_and_truncation(self):
        env = make_env("MultiObjectRearrange", n_objects=2)
        assert isinstance(env, MultiObjectRearrangeEnv)
        assert env.max_episode_steps == (2 * 3 - 1) * 20
        assert MultiObjectRearrangeEnv(2, mode="push").max_episode_steps == (2 * 3 - 1) * 15
        env = make_multi_object_rearrange_env(n_objects=1, max_episode_steps=3)
        td = env.rollout(10)  # stops at the first done
        assert td.shape == (3,)
        assert td["next", "truncated"].squeeze(-1).tolist() == [False, False, True]
        assert td["next", "done"].squeeze(-1).tolist() == [False, False, True]
        assert not td["next", "terminated"].any()
        env.close()


class TestResetAndSeeding:
    def test_seed_reproducible(self):
        a, b, c = (MultiObjectRearrangeEnv(3) for _ in range(3))
        a.set_seed(7)
        b.set_seed(7)
        c.set_seed(8)
        torch.manual_seed(0)
        ta = a.rollout(5)
        torch.manual_seed(0)
        tb = b.rollout(5)
        torch.manual_seed(0)
        tc = c.rollout(5)
        torch.testing.assert_close(ta["observation"], tb["observation"])
        torch.testing.assert_close(ta["next", "observation"], tb["next", "observation"])
        torch.testing.assert_close(ta["desired_goal"], tb["desired_goal"])
        assert not torch.allclose(ta["desired_goal"], tc["desired_goal"])
        assert not torch.allclose(ta["achieved_goal"][0], tc["achieved_goal"][0])
        for env in (a, b, c):
            env.close()

    @pytest.mark.parametrize("mode", ["rearrange", "push"])
    def test_starts_and_goals_do_not_overlap(self, mode):
        env = MultiObjectRearrangeEnv(4, mode=mode)
        env.set_seed(0)
        starts = []
        for _ in range(20):
            td = env.reset()
            for key in ("achieved_goal", "desired_goal"):
                xy = td[key].numpy()
                dist = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(4)
                assert dist.min() >= 2 * PUCK_RADIUS, (key, xy)
            start = td["achieved_goal"].numpy()
            assert np.linalg.norm(start - HAND_START_XY, axis=-1).min() >= 0.07
            starts.append(start)
            assert not td["is_success"].item()
        starts = np.stack(starts)
        if mode == "push":
            np.testing.assert_allclose(
                starts, np.broadcast_to(PUSH_STARTS, starts.shape), atol=1e-3
            )
        else:
            assert starts.std(0).min() > 0.03  # random starts
        env.close()

    @pytest.mark.parametrize("mode", ["rearrange", "push"])
    def test_random_hand_start(self, mode):
        env = MultiObjectRearrangeEnv(3, mode=mode, hand_start="random")
        env.set_seed(0)
        sl = observation_slices(3)["gripper_pos"]
        grips = []
        for _ in range(12):
            td = env.reset()
            grip = td["observation"][sl].numpy()
            assert np.all(grip[:2] >= HAND_LOW[:2] - 0.01) and np.all(
                grip[:2] <= HAND_HIGH[:2] + 0.01
            )
            start = td["achieved_goal"].numpy()
            assert np.linalg.norm(start - grip[:2], axis=-1).min() >= 0.07, (grip, start)
            if mode == "push":
                np.testing.assert_allclose(start, PUSH_STARTS[:3], atol=1e-3)
            # the pucks rest where they were put: a zero action leaves them there
            nxt = env.step(td.set("action", torch.zeros(2)))["next"]
            np.testing.assert_allclose(nxt["achieved_goal"].numpy(), start, atol=2e-3)
            grips.append(grip[:2])
        grips = np.stack(grips)
        assert grips.std(0).min() > 0.05  # spread over the box, not at the fixed start
        assert np.linalg.norm(grips - HAND_START_XY, axis=-1).max() > 0.1
        env.close()

    @pytest.mark.parametrize(
        "hand_range, rim_range, freed",
        [(None, None, False), ((0.25, 0.35), (0.2, 0.3), True), (None, (0.2, 0.3), True)],
    )
    def test_puck_at_a_rim_reachable_from_behind(self, hand_range, rim_range, freed):
        """With rims inside the gripper's box the gripper gets behind a puck at a rim."""
        env = MultiObjectRearrangeEnv(
            1, hand_range=hand_range, rim_range=rim_range, max_episode_steps=100
        )
        env.set_seed(0)
        td = env.reset()
        start_x = TABLE_CENTER[0] + env.rim_range[0] - PUCK_RADIUS  # against the +x rim
        env.sim.set_object_xy(np.array([[start_x, TABLE_CENTER[1]]]))
        # around the puck: +y, +x as far as the box allows, -y back to the puck's y, then -x
        for action, steps in (((0, 1), 6), ((1, 0), 25), ((0, -1), 6), ((-1, 0), 5)):
            for _ in range(steps):
                td = env.step(td.set("action", torch.tensor(action, dtype=torch.float32)))
                td = td["next"].clone()
        grip_high = env.sim.hand_high[:2]
        np.testing.assert_allclose(grip_high, TABLE_CENTER + env.hand_range)
        pushed_back = start_x - td["achieved_goal"][0, 0].item()
        if freed:
            assert pushed_back > 0.05, pushed_back
        else:  # the gripper stops 5 cm inside the table edge, in front of the puck
            assert pushed_back < 0.03, pushed_back
        env.close()

    @pytest.mark.parametrize(
        "hand_range, rim_range", [(None, None), ((0.25, 0.35), (0.2, 0.3)), (None, (0.2, 0.3))]
    )
    def test_gripper_cannot_push_a_puck_through_a_rim(self, hand_range, rim_range):
        """Pushed straight into the +x rim, the puck stops at it; without the fix it went through."""
        env = MultiObjectRearrangeEnv(
            1, hand_range=hand_range, rim_range=rim_range, action_scale=0.1, max_episode_steps=100
        )
        env.set_seed(0)
        td = env.reset()
        rim_x = TABLE_CENTER[0] + env.rim_range[0]
        push = td.set("action", torch.tensor([1.0, 0.0]))

        def deepest_centre_beyond_the_rim_face() -> float:
            env.sim.reset(
                np.array([[rim_x - PUCK_RADIUS - 0.02, TABLE_CENTER[1]]]),
                hand_xy=np.array([rim_x - 0.15, TABLE_CENTER[1]]),
            )
            deepest = -np.inf
            for _ in range(8):
                env.step(push)
                deepest = max(deepest, env.sim.object_xy()[0, 0] - rim_x)
            return deepest

        corrections = env.sim.rim_corrections
        assert deepest_centre_beyond_the_rim_face() <= -PUCK_RADIUS + RIM_TOLERANCE + 1e-6
        assert env.sim.rim_corrections > corrections  # the gripper did squeeze it
        env.sim.keep_pucks_inside_rims = False
        unfixed = deepest_centre_beyond_the_rim_face()
        if env.sim.hand_high[0] >= rim_x:  # the gripper reaches the rim: through it
            assert unfixed > 0.0, unfixed
        else:  # the gripper stops 5 cm short of the rim: pressed 2 cm deep into it
            assert unfixed > -PUCK_RADIUS + 0.01, unfixed
        env.close()

    def test_chain_episodes(self):
        """k episodes share one physical reset; new goals each time, away from the pucks."""
        env = MultiObjectRearrangeEnv(2, chain_episodes=3, max_episode_steps=6)
        env.set_seed(0)
        sl = observation_slices(2)["gripper_pos"]
        push = torch.tensor([1.0, 0.0])  # drives the gripper away from its start
        td = env.reset()
        np.testing.assert_allclose(td["observation"][sl][:2].numpy(), HAND_START_XY, atol=0.01)
        for episode in range(4):
            for _ in range(6):
                end = env.step(td.set("action", push))["next"]
                td = end.clone()
            assert end["truncated"].item()
            td = env.reset()
            assert td["step_count"].item() == 0
            grip = td["observation"][sl][:2].numpy()
            if episode != 2:  # episodes 2, 3 go on from where the last one ended; 5 from 4
                torch.testing.assert_close(td["observation"], end["observation"])
                assert np.linalg.norm(grip - HAND_START_XY) > 0.1
                moved = np.linalg.norm(td["desired_goal"] - end["desired_goal"], axis=-1)
                assert (moved > 0).all()  # new goals ...
                away = np.linalg.norm(td["desired_goal"] - td["achieved_goal"], axis=-1)
                assert (away >= env.min_goal_distance).all()  # ... none solved at the start
            else:  # the 4th episode starts from a full reset
                np.testing.assert_allclose(grip, HAND_START_XY, atol=0.01)
        # a reset in mid-episode is a full one
        env.step(td.set("action", push))
        td = env.reset()
        np.testing.assert_allclose(td["observation"][sl][:2].numpy(), HAND_START_XY, atol=0.01)
        env.close()

    def test_reset_restores_arm(self):
        env = MultiObjectRearrangeEnv(1)
        env.set_seed(0)
        td0 = env.reset()
        env.rollout(10, auto_reset=False, tensordict=td0)
        td1 = env.reset()
        sl = observation_slices(1)["gripper_pos"]
        torch.testing.assert_close(td0["observation"][sl], td1["observation"][sl])
        assert td1["step_count"].item() == 0
        env.close()


class TestBatched:
    def test_serial_env(self):
        env = SerialEnv(2, functools.partial(MultiObjectRearrangeEnv, 2))
        check_env_specs(env, seed=0)
        td = env.rollout(3)
        assert td["objects", "position"].shape == (2, 3, 2, 2)
        assert td["objects"].batch_size == (2, 3, 2)
        env.close()

    def test_parallel_env(self):
        env = ParallelEnv(
            2,
            functools.partial(MultiObjectRearrangeEnv, 2, from_pixels=True, segmentation=True),
            mp_start_method="spawn",
        )
        try:
            check_env_specs(env, seed=0)
            td = env.rollout(3)
            assert td["pixels"].shape == (2, 3, 64, 64, 3)
            assert td["goal_pixels"].shape == (2, 3, 64, 64, 3)
            # different seeds per worker: different goals
            assert not torch.equal(td["desired_goal"][0, 0], td["desired_goal"][1, 0])
        finally:
            env.close()


class TestRendering:
    def test_segmentation_ids_match_objects(self, pixel_env):
        env = pixel_env
        env.set_seed(0)
        td = env.reset()
        seg = td["segmentation"].numpy()
        assert set(np.unique(seg)) == {0, 1, 2, 3, 4}
        for k, xy in enumerate(td["achieved_goal"].numpy()):
            rows, cols = np.nonzero(seg == k + 1)
            centroid = np.array([rows.mean(), cols.mean()])
            np.testing.assert_allclose(centroid, _project(xy, 64), atol=1.0)
            # the blob has the puck's area (radius 0.035 m, 64 px for 0.74 m)
            area = np.pi * (PUCK_RADIUS / TOP_VIEW_EXTENT * 64) ** 2
            assert 0.6 * area < rows.size < 1.5 * area
        # the pixels show the pucks' colours where their ids are
        pixels = td["pixels"].numpy().astype(int)
        red = pixels[seg == 1].mean(0)
        assert red[0] > 150 and red[1] < 100 and red[2] < 100
        # moving puck 1 moves its id blob (and only it)
        xy = td["achieved_goal"].numpy().copy()
        xy[1] += [0.1, -0.05]
        env.sim.set_object_xy(xy)
        _, seg2 = env._get_renderer().render(env.sim.data, rgb=False, segmentation=True)
        rows, cols = np.nonzero(seg2 == 2)
        np.testing.assert_allclose([rows.mean(), cols.mean()], _project(xy[1], 64), atol=1.0)
        np.testing.assert_array_equal(seg2 == 1, seg == 1)
        # the robot has the last id
        assert (seg == 4).sum() > 20

    def test_goal_pixels_show_objects_at_goals(self):
        env = MultiObjectRearrangeEnv(
            3, from_pixels=True, segmentation=True, goal_pixels=True, goal_hide_arm=False
        )
        env.set_seed(1)
        td = env.reset()
        goal_xy = td["desired_goal"].numpy()
        # teleport the pucks to their goals and render: identical to the goal image
        state = env.sim.get_state()
        env.sim.set_object_xy(goal_xy)
        image, labels = env._get_renderer().render(env.sim.data, segmentation=True)
        np.testing.assert_array_equal(td["goal_pixels"].numpy(), image)
        np.testing.assert_array_equal(td["goal_segmentation"].numpy(), labels)
        env.sim.set_state(state)
        # the reset state was restored: the observed image shows the pucks at their starts
        assert not torch.equal(td["pixels"], td["goal_pixels"])
        for k in range(3):
            rows, cols = np.nonzero(td["goal_segmentation"].numpy() == k + 1)
            np.testing.assert_allclose(
                [rows.mean(), cols.mean()], _project(goal_xy[k], 64), atol=1.0
            )
        # constant within the episode
        steps = _steps(env, [[1.0, 0.0], [0.0, 1.0]])
        for nxt in steps:
            assert torch.equal(nxt["goal_pixels"], td["goal_pixels"])
        assert not torch.equal(steps[-1]["pixels"], td["pixels"])  # the arm moved
        env.close()

    def test_camera_zoom_magnifies_around_the_view_centre(self):
        zoom = 1.25
        env = MultiObjectRearrangeEnv(
            2, from_pixels=True, segmentation=True, goal_pixels=False, camera_zoom=zoom
        )
        env.set_seed(0)
        td = env.reset()
        seg = td["segmentation"].numpy()
        for k, xy in enumerate(td["achieved_goal"].numpy()):
            rows, cols = np.nonzero(seg == k + 1)
            # the point at the view centre stays put, distances from it grow by zoom
            rel = (xy - TOP_VIEW_CENTER) / (TOP_VIEW_EXTENT / zoom) + 0.5
            np.testing.assert_allclose([rows.mean(), cols.mean()], rel * 64 - 0.5, atol=1.0)
            area = np.pi * (PUCK_RADIUS / TOP_VIEW_EXTENT * zoom * 64) ** 2
            assert 0.7 * area < rows.size < 1.3 * area
        env.close()
        perspective = MultiObjectRearrangeEnv(2, camera="top_perspective", camera_zoom=2.0)
        model = perspective.sim.model
        fovy = model.cam_fovy[model.camera("top_perspective").id]
        np.testing.assert_allclose(np.tan(np.deg2rad(fovy) / 2), np.tan(np.deg2rad(22.5)) / 2)

    def test_robot_rgba_paints_the_robot_only(self):
        kwargs = dict(from_pixels=True, segmentation=True, goal_pixels=False)
        plain = MultiObjectRearrangeEnv(2, **kwargs)
        painted = MultiObjectRearrangeEnv(2, robot_rgba=(0.08, 0.08, 0.08, 1.0), **kwargs)
        plain.set_seed(3)
        painted.set_seed(3)
        a, b = plain.reset(), painted.reset()
        assert torch.equal(a["segmentation"], b["segmentation"])  # same scene, same layout
        robot = b["segmentation"] == 3
        rgb_a, rgb_b = a["pixels"][robot].float(), b["pixels"][robot].float()
        # Fetch's arm spans greys, white and blue; the painted one is uniformly dark
        assert rgb_a.std(0).max() > 40 and rgb_b.std(0).max() < 15 and rgb_b.max() < 60
        assert torch.equal(a["pixels"][~robot], b["pixels"][~robot])
        assert torch.equal(a["observation"], b["observation"])  # physics unchanged
        plain.close()
        painted.close()

    @pytest.mark.parametrize("rgba", [(0.1, 0.1, 0.1), (0.1, 0.1, 0.1, 2.0), "black"])
    def test_robot_rgba_bad_input(self, rgba):
        with pytest.raises(ValueError, match=r"robot_rgba must be 4 floats .* in \[0, 1\]"):
            MultiObjectRearrangeEnv(2, robot_rgba=rgba)

    def test_goal_hides_arm(self, pixel_env):
        td = pixel_env.reset()
        assert (td["segmentation"] == 4).any()
        assert not (td["goal_segmentation"] == 4).any()
        assert set(td["goal_segmentation"].unique().tolist()) == {0, 1, 2, 3}


class TestDynamics:
    def test_actions_move_the_gripper(self):
        env = MultiObjectRearrangeEnv(1, mode="push")
        env.reset()
        sl = observation_slices(1)["gripper_pos"]
        start = env.sim.grip_pos()
        steps = _steps(env, [[1.0, 0.0]] * 4)
        moved = steps[-1]["observation"][sl].numpy() - start
        assert moved[0] > 0.1 and abs(moved[1]) < 0.02 and abs(moved[2]) < 0.01
        steps = _steps(env, [[0.0, -1.0]] * 4)
        moved2 = steps[-1]["observation"][sl].numpy() - start
        assert moved2[1] < -0.1
        env.close()

    def test_full_action_mode_lifts_and_opens(self):
        env = MultiObjectRearrangeEnv(1, mode="push", action_mode="full")
        env.reset()
        sl = observation_slices(1)
        start = env.sim.grip_pos()
        nxt = _steps(env, [[0.0, 0.0, 1.0, 1.0]] * 5)[-1]
        assert nxt["observation"][sl["gripper_pos"]][2] > start[2] + 0.1
        assert (nxt["observation"][sl["gripper_state"]] > 0.02).all()  # fingers opened
        env.close()

    def test_scripted_push_moves_puck(self):
        env = MultiObjectRearrangeEnv(3, mode="push")
        env.reset()
        puck = PUSH_STARTS[0]  # (1.22, 0.60); the gripper starts at (1.10, 0.75)
        start_xy = env.sim.object_xy()
        for target in ([puck[0] - 0.08, puck[1]], [puck[0] + 0.05, puck[1]]):
            for _ in range(30):
                grip = env.sim.grip_pos()[:2]
                _steps(env, [np.clip((np.array(target) - grip) / 0.05, -1, 1)])
        end_xy = env.sim.object_xy()
        assert end_xy[0, 0] - start_xy[0, 0] > 0.08  # pushed along +x
        assert abs(end_xy[0, 1] - start_xy[0, 1]) < 0.04
        np.testing.assert_allclose(end_xy[1:], start_xy[1:], atol=1e-3)  # others untouched
        env.close()

    def test_success_when_objects_at_goals(self):
        env = MultiObjectRearrangeEnv(2, terminate_on_success=True)
        env.set_seed(2)
        td = env.reset()
        assert not td["is_success"].item()
        env.sim.set_object_xy(td["desired_goal"].numpy())
        nxt = _steps(env, [[0.0, 0.0]])[0]
        assert nxt["is_success"].item() and nxt["terminated"].item() and nxt["done"].item()
        assert (nxt["object_distance"] < 0.05).all()
        assert nxt["reward"].item() == pytest.approx(-nxt["object_distance"].sum().item())
        # one puck away from its goal: no success
        xy = td["desired_goal"].numpy().copy()
        xy[0, 0] += 0.07
        env.sim.set_object_xy(xy)
        nxt = _steps(env, [[0.0, 0.0]])[0]
        assert not nxt["is_success"].item() and not nxt["done"].item()
        env.close()


class TestControlLabels:
    def test_specs_and_reset(self):
        env = MultiObjectRearrangeEnv(2, control_labels=True)
        check_env_specs(env, seed=0)
        td = env.reset()
        assert td["control"].shape == (2,) and td["control"].dtype == torch.bool
        assert not td["control"].any() and not td["contact"].any()
        env.close()

    def test_labels_do_not_change_the_real_step(self):
        plain = MultiObjectRearrangeEnv(3, mode="push")
        labelled = MultiObjectRearrangeEnv(3, mode="push", control_labels=True)
        plain.reset()
        labelled.reset()
        actions = [[-0.2, -1.0]] * 3 + [[1.0, 0.0]] * 6  # towards and into puck 0
        a = _steps(plain, actions)
        b = _steps(labelled, actions)
        for x, y in zip(a, b):
            assert torch.equal(x["observation"], y["observation"])
        assert any(y["control"][0] for y in b)  # the simulation ran and found control
        plain.close()
        labelled.close()

    def test_scripted_push_has_control_and_contact_on_the_pushed_puck(self):
        env = MultiObjectRearrangeEnv(3, mode="push", control_labels=True)
        env.reset()
        puck = PUSH_STARTS[0]
        control, contact = [], []
        for target in ([puck[0] - 0.08, puck[1]], [puck[0] + 0.05, puck[1]]):
            for _ in range(15):
                grip = env.sim.grip_pos()[:2]
                nxt = _steps(env, [np.clip((np.array(target) - grip) / 0.05, -1, 1)])[0]
                control.append(nxt["control"])
                contact.append(nxt["contact"])
        control, contact = torch.stack(control), torch.stack(contact)
        assert control[:, 0].sum() >= 3 and contact[:, 0].any()
        assert not control[:, 1:].any() and not contact[:, 1:].any()  # untouched pucks
        assert not control[0].any()  # the first step: the gripper is out of reach
        # a puck touching the gripper after step t can be moved by the action at t + 1
        touching = contact[:-1, 0].nonzero().squeeze(-1)
        assert control[touching + 1, 0].all()
        env.close()


class TestBadArgs:
    @pytest.mark.parametrize("n_objects", [0, 5])
    def test_n_objects_range(self, n_objects):
        with pytest.raises(ValueError, match="n_objects must be in 1..4"):
            MultiObjectRearrangeEnv(n_objects)

    def test_n_objects_type(self):
        with pytest.raises(TypeError, match="n_objects must be an int"):
            MultiObjectRearrangeEnv(2.0)

    @pytest.mark.parametrize(
        "kwargs, name",
        [
            ({"mode": "stack"}, "mode"),
            ({"action_mode": "joint"}, "action_mode"),
            ({"reward_type": "dense"}, "reward_type"),
            ({"camera": "side"}, "camera"),
            ({"hand_start": "corner"}, "hand_start"),
        ],
    )
    def test_unknown_options(self, kwargs, name):
        with pytest.raises(ValueError, match=f"Unknown {name}="):
            MultiObjectRearrangeEnv(2, **kwargs)

    def test_bad_sizes(self):
        with pytest.raises(ValueError, match="image_size"):
            MultiObjectRearrangeEnv(2, from_pixels=True, image_size=0)
        with pytest.raises(ValueError, match="max_episode_steps"):
            MultiObjectRearrangeEnv(2, max_episode_steps=0)
        with pytest.raises(ValueError, match="chain_episodes"):
            MultiObjectRearrangeEnv(2, chain_episodes=0)
        with pytest.raises(ValueError, match="control_tol"):
            MultiObjectRearrangeEnv(2, control_labels=True, control_tol=-1.0)
        with pytest.raises(ValueError, match="control_gate_distance"):
            MultiObjectRearrangeEnv(2, control_labels=True, control_gate_distance=0.0)
        with pytest.raises(ValueError, match="camera_zoom must be > 0"):
            MultiObjectRearrangeEnv(2, camera_zoom=0.0)

    @pytest.mark.parametrize(
        "kwargs, match",
        [
            # a str is a sequence: "64" used to render 6x4 images
            ({"image_size": "64"}, r"image_size must be an int or a pair.*got '64'"),
            # used to be truncated to (0, 64) and reported as such
            ({"image_size": (0.5, 64)}, r"image_size .* its height is 0\.5 \(in \(0\.5, 64\)\)"),
            ({"image_size": 64.5}, r"image_size must be an int .*got 64\.5"),
            ({"image_size": (64, 64, 3)}, "image_size must be an int or a pair"),
            ({"image_size": True}, "image_size must be an int or a pair"),
            ({"max_episode_steps": 2.5}, "max_episode_steps must be an int"),
            ({"distance_threshold": -1.0}, r"distance_threshold must be > 0 \(metres\), got -1\.0"),
            ({"distance_threshold": 0.0}, r"distance_threshold must be > 0"),
            ({"distance_threshold": float("nan")}, "distance_threshold must be a finite number"),
            ({"distance_threshold": "0.05"}, "distance_threshold must be a finite number"),
            ({"action_scale": -1}, r"action_scale must be > 0 \(metres\), got -1"),
            ({"action_scale": float("inf")}, "action_scale must be a finite number"),
            ({"min_goal_distance": -0.1}, r"min_goal_distance must be >= 0"),
            ({"object_range": (0.1,)}, r"object_range must be a pair \(x, y\)"),
            ({"object_range": (0.1, -0.1)}, r"object_range\[1\] must be >= 0"),
            ({"object_range": (0.1, float("nan"))}, r"object_range\[1\] must be a finite"),
            ({"object_range": (0.3, 0.2)}, "object_range=.* puts pucks off the table"),
            (
                {"object_range": (0.15, 0.25), "rim_range": (0.15, 0.3)},
                r"across its rims; the largest is \(0\.115, 0\.265\)",
            ),
            ({"rim_range": (0.3, 0.3)}, r"rim_range=\(0\.3, 0\.3\) puts the rims off the table"),
            ({"rim_range": 0.2}, r"rim_range must be a pair \(x, y\)"),
            ({"rim_range": (0.2, 0.0)}, r"rim_range\[1\] must be > 0"),
            ({"hand_range": (0.15, 0.3)}, r"hand_range=\(0\.15, 0\.3\) is outside what the arm"),
            ({"hand_range": (0.25, 0.5)}, r"y at most 0\.40"),
            ({"hand_range": (0.25, float("nan"))}, r"hand_range\[1\] must be a finite"),
            ({"control_tol": float("nan")}, "control_tol must be a finite number"),
        ],
    )
    def test_bad_numeric_arguments(self, kwargs, match):
        with pytest.raises(ValueError, match=match):
            MultiObjectRearrangeEnv(2, **kwargs)

    @pytest.mark.parametrize("mode", ["rearrange", "push"])
    def test_pucks_that_do_not_fit_fail_at_construction(self, mode):
        # used to fail only at the first reset()
        with pytest.raises(ValueError, match=r"object_range=\(0\.01, 0\.01\) is too small for "):
            MultiObjectRearrangeEnv(4, mode=mode, object_range=(0.01, 0.01))
        # goals cannot be 1 m from their starts in a 0.3 x 0.5 m area
        with pytest.raises(ValueError, match="min_goal_distance=1.0 m"):
            MultiObjectRearrangeEnv(1, mode=mode, min_goal_distance=1.0)
        # a thin strip holds 4 pucks in a row: accepted, and it resets
        env = MultiObjectRearrangeEnv(4, mode=mode, object_range=(0.0, 0.215))
        env.reset()
        env.close()

    def test_bad_action_shape(self):
        env = MultiObjectRearrangeEnv(1)
        env.reset()
        with pytest.raises(ValueError, match="action of shape"):
            _steps(env, [[0.0, 0.0, 0.0, 0.0]])

    def test_step_before_reset(self):
        # used to run with a zero desired_goal
        env = MultiObjectRearrangeEnv(1)
        with pytest.raises(RuntimeError, match=r"step\(\) was called before reset\(\)"):
            _steps(env, [[0.0, 0.0]])
        env.reset()
        _steps(env, [[0.0, 0.0]])
        env.close()


class TestNonFiniteActions:
    @pytest.mark.parametrize(
        "action_mode, bad, match",
        [
            ("xy", [float("nan"), 0.5], r"Non-finite action in 'action': 1 of 2 .*\[0\]=nan"),
            ("full", [0.5, 0.0, float("inf"), 0.0], r"1 of 4 entries .*\[2\]=inf"),
            ("full", [float("-inf"), 0.0, 0.0, float("nan")], r"2 of 4 .*\[0\]=-inf, \[3\]=nan"),
        ],
    )
    def test_raises_before_the_simulator_and_env_stays_usable(self, action_mode, bad, match):
        # used to reset the physics mid-episode (pucks jumped off the table) without an error
        dim = len(bad)
        actions = [np.full(dim, 0.5), np.full(dim, -0.3)]
        envs = [MultiObjectRearrangeEnv(2, action_mode=action_mode) for _ in range(2)]
        for env in envs:
            env.set_seed(4)
            env.reset()
            _steps(env, actions[:1])
        env, twin = envs
        state, goal = env.sim.get_state(), env._goal.copy()
        with pytest.raises(ValueError, match=match):
            _steps(env, [bad])
        np.testing.assert_array_equal(env.sim.get_state(), state)  # nothing simulated
        np.testing.assert_array_equal(env._goal, goal)
        # the next finite step is exactly the one of an env that never saw the bad action
        got, want = _steps(env, actions[1:])[0], _steps(twin, actions[1:])[0]
        assert got["step_count"].item() == 2
        for key in ("observation", "achieved_goal", "desired_goal", "reward"):
            torch.testing.assert_close(got[key], want[key], rtol=0, atol=0)
        for e in envs:
            e.close()

    def test_with_control_labels(self):
        env = MultiObjectRearrangeEnv(1, control_labels=True, control_gate_distance=None)
        env.reset()
        state = env.sim.get_state()
        with pytest.raises(ValueError, match="Non-finite action in 'action'"):
            _steps(env, [[0.0, float("nan")]])
        np.testing.assert_array_equal(env.sim.get_state(), state)
        env.close()


class TestGoalDistance:
    @pytest.mark.parametrize("mode", ["rearrange", "push"])
    def test_no_episode_starts_solved(self, mode):
        # with 1 puck, 4-6 % of the episodes used to start solved
        env = MultiObjectRearrangeEnv(1, mode=mode)
        assert env.min_goal_distance == pytest.approx(2 * env.distance_threshold)
        env.set_seed(0)
        distances = []
        for _ in range(200):
            td = env.reset()
            assert not td["is_success"].item()
            distances.append(td["object_distance"].item())
            np.testing.assert_allclose(
                td["object_distance"].numpy(),
                np.linalg.norm(td["achieved_goal"].numpy() - td["desired_goal"].numpy(), axis=-1),
                atol=1e-6,
            )
        assert min(distances) >= env.min_goal_distance - 1e-6
        # goals still cover the area, not just its far corners
        assert min(distances) < env.min_goal_distance + 0.05
        env.close()

    def test_custom_min_goal_distance_for_every_puck(self):
        env = MultiObjectRearrangeEnv(3, min_goal_distance=0.25, distance_threshold=0.02)
        env.set_seed(1)
        for _ in range(30):
            td = env.reset()
            assert (td["object_distance"] >= 0.25 - 1e-6).all()
        env.close()

    def test_rendering_without_gl_backend(self, monkeypatch):
        monkeypatch.setenv("MUJOCO_GL", "no-such-backend")
        with pytest.raises(RuntimeError, match="MUJOCO_GL"):
            MultiObjectRearrangeEnv(2, from_pixels=True)
        with pytest.raises(RuntimeError, match="MUJOCO_GL"):
            MultiObjectRearrangeEnv(2, segmentation=True)
        # state-only envs do not need GL
        MultiObjectRearrangeEnv(2).close()


@pytest.mark.parametrize(
    "camera, zoom, size",
    [("top", 1.0, 64), ("top", 1.25, 64), ("top_perspective", 1.0, (48, 64))],
)
def test_image_coordinates_land_on_the_rendered_pucks_and_hand_where_is_the_gripper(
    camera, zoom, size
):
    """Each puck's projected centre is its segmentation mask's centroid (slot where units)."""
    from torchrl_oc.transforms import slot_where

    env = MultiObjectRearrangeEnv(
        3, segmentation=True, camera=camera, camera_zoom=zoom, image_size=size, hand_where=True
    )
    env.set_seed(0)
    td = env.rollout(4, break_when_any_done=False)
    seg = td["next", "segmentation"][-1]
    centroids = slot_where(torch.stack([(seg == k + 1).float() for k in range(3)]))[:, :2]
    projected = env.image_coordinates(env.sim.object_pos())
    pixel = 2 / max(seg.shape)  # one pixel in where units
    assert (projected.float() - centroids).abs().max() < 0.5 * pixel
    grip = td["next", "observation"][:, :3]
    torch.testing.assert_close(
        td["next", "hand_where"], env.image_coordinates(grip).float(), atol=1e-6, rtol=0
    )
    assert td["next", "hand_where"][:, 0].std() > 0  # the gripper moved in the image
    with pytest.raises(ValueError, match=r"world points \[\.\.\., 3\]"):
        env.image_coordinates(np.zeros(2))
    env.close()
