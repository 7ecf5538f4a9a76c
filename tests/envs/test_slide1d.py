"""Tests of the Slide1D environment (torchrl_oc/envs/slide1d.py)."""

import math
import re

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import ParallelEnv, SerialEnv
from torchrl.envs.utils import check_env_specs, step_mdp

from torchrl_oc.envs import make_env
from torchrl_oc.envs.slide1d import SLIDE1D_ENTITY_SLICES, Slide1DEnv, make_slide1d_env

D, SPEED, MU = 0.1, 0.1, 0.01  # the defaults: contact distance, agent speed, friction


def _set_state(env, obs, goal, step_count=None):
    """Put ``env`` into the given state through the public ``reset(set_state=True)``."""
    td = TensorDict(
        {
            "observation": obs.reshape(*env.batch_size, 4),
            "desired_goal": goal.reshape(*env.batch_size, 1),
        },
        batch_size=env.batch_size,
    )
    if step_count is not None:
        td["step_count"] = step_count
    return env.reset(td, set_state=True)


def _step(env, td, action):
    td = td.clone()
    td["action"] = action.reshape(*env.batch_size, 1).to(torch.float32)
    return env.step(td)


def _edge_states():
    """(agent pos, agent vel, object pos, object vel) on and around the control boundary."""
    rows = [
        (0.0, 0.0, 0.1, 0.0),  # touching, at rest
        (0.0, 0.0, 0.2, 0.0),  # gap == agent speed
        (0.0, 0.0, 0.1999, 0.0),  # gap just below agent speed
        (0.0, 0.0, 0.2001, 0.0),  # gap just above agent speed
        (0.0, 0.05, 0.15, 0.2),  # object sliding away fast
        (0.0, 0.0, 0.15, 0.02),  # object sliding slowly, still reachable
        (0.85, 0.0, 1.0, 0.0),  # object pinned at the wall
        (0.85, 0.0, 0.97, 0.0),  # object just before the wall
        (0.5, 0.0, 0.95, 0.1),  # object arriving at the wall this step
        (-1.0, 0.0, -0.9, 0.0),  # agent at the left wall, touching
        (-1.0, 0.0, -0.75, 0.0),  # agent at the left wall, out of reach
        (0.3, 0.1, 0.4, 0.1),  # pushing, object moving with the agent
    ]
    return torch.tensor(rows, dtype=torch.float32)


def _random_states(n, generator):
    """Random valid states concentrated near the control boundary (and some at the wall)."""
    u = torch.rand(n, 4, generator=generator)
    agent = -1.0 + 1.85 * u[:, 0]
    obj_vel = torch.where(u[:, 3] < 0.5, torch.zeros(n), 0.06 * u[:, 3])
    # the gap to the object's position after its free slide is close to the agent's reach
    reach_gap = SPEED + 0.04 * (u[:, 1] - 0.5) + 0.3 * (u[:, 2] < 0.2) * u[:, 2]
    gap = (reach_gap - (obj_vel - MU).clamp_min(0)).clamp_min(0)
    obj = (agent + D + gap).clamp_max(1.0)
    agent = torch.minimum(agent, obj - D)
    return torch.stack([agent, torch.zeros(n), obj, obj_vel], -1)


def _visited_states(n, seed):
    """States visited under the uniform random policy (moving objects, pushes, resets)."""
    torch.manual_seed(seed)
    env = Slide1DEnv(batch_size=(n,), seed=seed)
    data = env.rollout(30, break_when_any_done=False)
    idx = torch.randint(0, 30, (n,))
    return data["observation"][torch.arange(n), idx]


class TestSpecs:
    @pytest.mark.parametrize("batch_size", [(), (3,), (2, 3)])
    def test_check_env_specs(self, batch_size):
        env = Slide1DEnv(batch_size=batch_size, seed=0)
        check_env_specs(env)
        assert env.action_spec.shape == (*batch_size, 1)
        assert (env.action_spec.space.low == -1).all() and (env.action_spec.space.high == 1).all()

    @pytest.mark.parametrize("batch_size", [(), (5,), (2, 3)])
    def test_reset_and_step_shapes_and_dtypes(self, batch_size):
        env = Slide1DEnv(batch_size=batch_size, seed=0)
        td = env.reset()
        assert td["observation"].shape == (*batch_size, 4)
        for key in ["achieved_goal", "desired_goal", "step_count", "is_success", "control"]:
            assert td[key].shape == (*batch_size, 1), key
        assert td["observation"].dtype == torch.float32
        assert td["step_count"].dtype == torch.int64 and (td["step_count"] == 0).all()
        assert not td["control"].any() and not td["contact"].any()
        out = _step(env, td, torch.zeros(batch_size))["next"]
        assert out["reward"].shape == (*batch_size, 1) and out["reward"].dtype == torch.float32
        for key in ["done", "terminated", "truncated", "is_success", "control", "contact"]:
            assert out[key].shape == (*batch_size, 1) and out[key].dtype == torch.bool, key
        assert (out["step_count"] == 1).all()
        obj = SLIDE1D_ENTITY_SLICES["object_pos"]
        torch.testing.assert_close(out["achieved_goal"], out["observation"][..., obj])

    def test_custom_nested_keys(self):
        env = Slide1DEnv(
            batch_size=(3,),
            seed=0,
            observation_key=("state", "obs"),
            action_key=("agent", "action"),
            reward_key=("agent", "reward"),
            control_key=("labels", "control"),
        )
        check_env_specs(env)
        data = env.rollout(4)
        assert data["next", "state", "obs"].shape == (3, 4, 4)
        assert data["next", "labels", "control"].dtype == torch.bool
        assert "observation" not in data.keys()

    def test_make_env_and_factory(self):
        env = make_env("Slide1D", batch_size=(2,), seed=0)
        assert isinstance(env, Slide1DEnv) and env.batch_size == (2,)
        assert isinstance(make_slide1d_env(), Slide1DEnv)


class TestEpisodes:
    def test_rollout_truncates_at_30(self):
        env = Slide1DEnv(seed=0)
        data = env.rollout(100)  # stops at the first done
        assert data.shape == (30,)
        assert data["next", "truncated"][-1].all() and data["next", "done"][-1].all()
        assert not data["next", "done"][:-1].any()
        assert not data["next", "terminated"].any()
        assert data["next", "step_count"][:, 0].tolist() == list(range(1, 31))

    def test_batched_rollout_truncates_together(self):
        env = Slide1DEnv(batch_size=(4, 8), seed=0, max_episode_steps=7)
        data = env.rollout(7, break_when_any_done=False)
        assert data.shape == (4, 8, 7)
        assert data["next", "truncated"][..., -1, :].all()
        assert not data["next", "truncated"][..., :-1, :].any()

    def test_auto_reset_after_truncation(self):
        env = Slide1DEnv(batch_size=(3,), seed=0)
        data = env.rollout(65, break_when_any_done=False)
        steps = data["next", "step_count"][0, :, 0].tolist()
        assert steps == list(range(1, 31)) * 2 + list(range(1, 6))
        # a new episode starts from a fresh random state (the goal is resampled)
        assert (data["desired_goal"][:, 30] != data["desired_goal"][:, 29]).all()

    def test_partial_reset(self):
        env = Slide1DEnv(batch_size=(4,), seed=0)
        td = env.reset()
        for _ in range(3):
            td = step_mdp(_step(env, td, torch.ones(4)))
        before = td.clone()
        td["_reset"] = torch.tensor([[True], [False], [True], [False]])
        after = env.reset(td)
        assert after["step_count"][:, 0].tolist() == [0, 3, 0, 3]
        kept = torch.tensor([1, 3])
        torch.testing.assert_close(after["observation"][kept], before["observation"][kept])
        torch.testing.assert_close(after["desired_goal"][kept], before["desired_goal"][kept])
        assert (after["desired_goal"][[0, 2]] != before["desired_goal"][[0, 2]]).all()
        assert (after["observation"][[0, 2], 1] == 0).all()  # fresh agent at rest
        # the kept sub-envs continue their episode from where they were
        nxt = _step(env, after, torch.zeros(4))["next"]
        assert nxt["step_count"][:, 0].tolist() == [1, 4, 1, 4]
        torch.testing.assert_close(
            nxt["observation"][kept, 0], before["observation"][kept, 0]
        )  # action 0: agent stays

    def test_partial_reset_2d_batch(self):
        env = Slide1DEnv(batch_size=(2, 3), seed=0)
        td = step_mdp(_step(env, env.reset(), torch.ones(2, 3)))
        mask = torch.tensor([[True, False, False], [False, False, True]]).unsqueeze(-1)
        td["_reset"] = mask
        after = env.reset(td)
        assert (after["step_count"] == (~mask).long()).all()
        nxt = _step(env, after, torch.zeros(2, 3))["next"]
        assert (nxt["step_count"] == torch.where(mask, 1, 2)).all()


class TestSeeding:
    @staticmethod
    def _trajectory(env, n=30):
        gen = torch.Generator().manual_seed(123)
        td, obs = env.reset(), []
        for _ in range(n):
            action = torch.rand(*env.batch_size, 1, generator=gen) * 2 - 1
            td, _ = env.step_and_maybe_reset(_with_action(td, action))
            obs.append(torch.cat([td["observation"], td["desired_goal"]], -1))
        return torch.stack(obs)

    def test_same_seed_same_trajectory(self):
        a = self._trajectory(Slide1DEnv(batch_size=(16,), seed=7), n=40)
        b = self._trajectory(Slide1DEnv(batch_size=(16,), seed=7), n=40)
        c = self._trajectory(Slide1DEnv(batch_size=(16,), seed=8), n=40)
        assert torch.equal(a, b)
        assert not torch.equal(a, c)

    def test_set_seed_restarts_the_generator(self):
        env = Slide1DEnv(batch_size=(8,), seed=0)
        env.set_seed(5)
        first = env.reset()["observation"]
        env.reset()
        env.set_seed(5)
        assert torch.equal(env.reset()["observation"], first)

    def test_global_seed_when_no_seed_given(self):
        torch.manual_seed(3)
        a = Slide1DEnv(batch_size=(8,)).reset()["observation"]
        torch.manual_seed(3)
        b = Slide1DEnv(batch_size=(8,)).reset()["observation"]
        assert torch.equal(a, b)


def _with_action(td, action):
    td["action"] = action
    return td


class TestControlLabel:
    def _brute_force(self, states, goal_offset=0.3, n_actions=41):
        """Step every state with many actions; control iff the next object states differ."""
        n = states.shape[0]
        env = Slide1DEnv(batch_size=(n, n_actions), seed=0)
        gen = torch.Generator().manual_seed(0)
        actions = torch.cat(
            [torch.linspace(-1, 1, 21), torch.rand(n_actions - 21, generator=gen) * 2 - 1]
        )
        obs = states[:, None].expand(n, n_actions, 4)
        goal = (states[:, 2:3] + goal_offset).clamp(-1, 1)[:, None].expand(n, n_actions, 1)
        td = _set_state(env, obs.contiguous(), goal.contiguous())
        out = _step(env, td, actions.expand(n, n_actions))["next"]
        nxt = out["observation"][..., 2:4]  # object position and velocity
        brute = (nxt != nxt[:, :1]).any(-1).any(-1)
        label = out["control"][..., 0]
        assert (label == label[:, :1]).all(), "the label must not depend on the action taken"
        return label[:, 0], brute, out

    def test_matches_brute_force_on_edge_states(self):
        label, brute, _ = self._brute_force(_edge_states())
        assert torch.equal(label, brute)
        expected = [True, None, True, False, False, True, False, True, False, True, False, True]
        for i, value in enumerate(expected):
            if value is not None:
                assert bool(label[i]) is value, (i, _edge_states()[i])

    def test_matches_brute_force_on_random_and_visited_states(self):
        gen = torch.Generator().manual_seed(1)
        states = torch.cat([_random_states(300, gen), _visited_states(200, seed=2)])
        label, brute, _ = self._brute_force(states)
        assert torch.equal(label, brute)
        # the test is not trivial: both classes are well represented
        assert 0.2 < label.float().mean() < 0.8, label.float().mean()

    def test_matches_exact_arithmetic_condition(self):
        """control <=> the max-range action reaches the freely sliding, unpinned object."""
        gen = torch.Generator().manual_seed(4)
        states = _random_states(2000, gen)
        env = Slide1DEnv(batch_size=(2000,), seed=0)
        td = _set_state(env, states, torch.zeros(2000, 1))
        label = _step(env, td, torch.zeros(2000))["next", "control"][:, 0]
        s = states.double()
        o_free = (s[:, 2] + (s[:, 3] - MU).clamp_min(0)).clamp_max(1.0)
        margin = torch.minimum(s[:, 0] + SPEED, torch.full_like(o_free, 1.0 - D)) + D - o_free
        exact = (margin > 0) & (o_free < 1.0)
        clear = (margin.abs() > 1e-5) & ((1.0 - o_free).abs() > 1e-5)
        assert clear.float().mean() > 0.9
        assert torch.equal(label[clear], exact[clear])


class TestPhysics:
    def test_object_moves_only_on_contact(self):
        torch.manual_seed(0)
        env = Slide1DEnv(batch_size=(512,), seed=0)
        data = env.rollout(30, break_when_any_done=False)
        obs, nxt = data["observation"], data["next", "observation"]
        contact = data["next", "contact"][..., 0]
        assert contact.any() and (~contact).any()
        free_vel = (obs[..., 3] - MU).clamp_min(0)
        free_pos = (obs[..., 2] + free_vel).clamp_max(1.0)
        # no contact: the object follows its own slide, whatever the action
        torch.testing.assert_close(nxt[..., 2][~contact], free_pos[~contact])
        at_rest = (~contact) & (obs[..., 3] == 0)
        assert at_rest.any() and torch.equal(nxt[..., 2][at_rest], obs[..., 2][at_rest])
        # contact: the object is pushed ahead of its free position, in front of the agent
        assert (nxt[..., 2][contact] >= free_pos[contact]).all()
        torch.testing.assert_close(
            nxt[..., 2][contact], (nxt[..., 0][contact] + D).clamp_max(1.0), atol=1e-6, rtol=0
        )
        # the agent never passes the object and both stay in the world
        assert (nxt[..., 2] - nxt[..., 0] >= D - 1e-6).all()
        assert (nxt[..., 0] >= -1).all() and (nxt[..., 2] <= 1).all()
        # contact implies control (the reverse does not hold)
        assert data["next", "control"][..., 0][contact].all()

    def test_push_then_slide_with_friction(self):
        env = Slide1DEnv(seed=0)
        td = _set_state(env, torch.tensor([0.0, 0.0, 0.1, 0.0]), torch.tensor([0.9]))
        td = _step(env, td, torch.ones(1))
        out = td["next"]
        assert out["contact"].item() and out["control"].item()
        assert out["observation"][2].item() == pytest.approx(0.2, abs=1e-6)
        assert out["observation"][3].item() == pytest.approx(
            SPEED, abs=1e-6
        )  # takes the agent's velocity
        positions = []
        td = step_mdp(td)
        for _ in range(12):  # back off: the object slides and stops
            td = _step(env, td, -torch.ones(1))
            assert not td["next", "contact"].item()
            positions.append(td["next", "observation"][2].item())
            td = step_mdp(td)
        slide = sum(SPEED - MU * k for k in range(1, 11))  # 0.45
        assert positions[-1] == pytest.approx(0.2 + slide, abs=1e-5)
        assert positions[-1] == positions[-2]  # at rest
        assert td["observation"][3].item() == 0

    def test_wall_stops_object_and_removes_control(self):
        env = Slide1DEnv(seed=0)
        td = _set_state(env, torch.tensor([0.85, 0.0, 0.95, 0.0]), torch.tensor([0.5]))
        td = step_mdp(_step(env, td, torch.ones(1)))
        assert td["observation"][2].item() == 1.0 and td["observation"][3].item() == 0.0
        assert td["observation"][0].item() == pytest.approx(0.9)  # the agent is blocked
        out = _step(env, td, torch.ones(1))["next"]
        assert not out["control"].item() and out["observation"][2].item() == 1.0

    def test_actions_are_clipped(self):
        env = Slide1DEnv(batch_size=(2,), seed=0)
        state = torch.tensor([[0.0, 0.0, 0.5, 0.0]] * 2)
        td = _set_state(env, state, torch.zeros(2, 1))
        out = _step(env, td, torch.tensor([5.0, 1.0]))["next"]
        assert torch.equal(out["observation"][0], out["observation"][1])


class TestReward:
    def test_sparse_reward_and_success(self):
        env = Slide1DEnv(batch_size=(3,), seed=0)
        state = torch.tensor([[0.0, 0.0, 0.5, 0.0]] * 3)
        goal = torch.tensor([[0.5], [0.53], [0.7]])  # at, within tolerance, far
        out = _step(env, _set_state(env, state, goal), -torch.ones(3))["next"]
        assert out["reward"][:, 0].tolist() == [0.0, 0.0, -1.0]
        assert out["is_success"][:, 0].tolist() == [True, True, False]
        assert not out["done"].any()  # success does not end the episode

    def test_tolerance_argument(self):
        env = Slide1DEnv(seed=0, tolerance=0.01)
        td = _set_state(env, torch.tensor([0.0, 0.0, 0.5, 0.0]), torch.tensor([0.53]))
        assert _step(env, td, -torch.ones(1))["next", "reward"].item() == -1.0

    def test_random_policy_interacts(self):
        torch.manual_seed(0)
        env = Slide1DEnv(batch_size=(1024,), seed=0)
        data = env.rollout(30, break_when_any_done=False)
        control = data["next", "control"].float().mean().item()
        assert 0.05 < control < 0.5, control
        assert data["next", "control"].any(-2).float().mean() > 0.5  # most episodes interact
        assert data["next", "is_success"].any()


class TestBatchedEnvs:
    def test_serial_env(self):
        env = SerialEnv(2, make_slide1d_env)
        check_env_specs(env)
        data = env.rollout(31, break_when_any_done=False)
        assert data["next", "step_count"][:, -1, 0].tolist() == [1, 1]
        env.close()

    def test_serial_env_of_batched_envs(self):
        env = SerialEnv(2, make_slide1d_env, create_env_kwargs={"batch_size": (3,)})
        check_env_specs(env)
        env.close()

    def test_parallel_env(self):
        env = ParallelEnv(2, make_slide1d_env, create_env_kwargs={"seed": 0})
        try:
            check_env_specs(env)
            data = env.rollout(31, break_when_any_done=False)
            assert data["next", "truncated"][:, 29].all()
            assert data["next", "step_count"][:, -1, 0].tolist() == [1, 1]
        finally:
            env.close()


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_device():
    env = Slide1DEnv(batch_size=(64,), device="cuda", seed=0)
    check_env_specs(env)
    data = env.rollout(30)
    assert data.device.type == "cuda" and data["next", "truncated"][:, -1].all()
    cpu = Slide1DEnv(batch_size=(64,), seed=0)
    states = data["observation"][:, 10].cpu()
    goal = data["desired_goal"][:, 10].cpu()
    label_cpu = _step(cpu, _set_state(cpu, states, goal), torch.ones(64))["next", "control"]
    label_gpu = data["next", "control"][:, 10].cpu()
    assert torch.equal(label_cpu, label_gpu)  # the label depends on the state only


class TestBadArgs:
    @pytest.mark.parametrize(
        "kwargs, match",
        [
            ({"batch_size": (-1,)}, "batch_size"),
            ({"batch_size": (2, 0)}, "batch_size"),
            ({"batch_size": "abc"}, "batch_size"),
            ({"tolerance": 0.0}, "tolerance"),
            ({"tolerance": -0.1}, "tolerance"),
            ({"tolerance": math.nan}, "tolerance"),
            ({"max_episode_steps": 0}, "max_episode_steps"),
            ({"max_episode_steps": 2.5}, "max_episode_steps"),
            ({"agent_speed": 0.0}, "agent_speed"),
            ({"friction": -1.0}, "friction"),
            ({"contact_distance": -0.1}, "contact_distance"),
            ({"world_bounds": (1.0, -1.0)}, "world_bounds"),
            ({"world_bounds": (0.0,)}, "world_bounds"),
            ({"agent_init_range": (-2.0, 0.0)}, "agent_init_range"),
            ({"max_initial_gap": 5.0}, "agent_init_range"),
            ({"goal_range": (0.0, 3.0)}, "goal_range"),
        ],
    )
    def test_bad_constructor_args(self, kwargs, match):
        with pytest.raises(ValueError, match=match):
            Slide1DEnv(**kwargs)

    def test_bad_set_state(self):
        env = Slide1DEnv(seed=0)
        with pytest.raises(ValueError, match="right of the agent"):
            _set_state(env, torch.tensor([0.5, 0.0, 0.45, 0.0]), torch.zeros(1))
        with pytest.raises(ValueError, match="velocity"):
            _set_state(env, torch.tensor([0.0, 0.0, 0.5, -0.1]), torch.zeros(1))
        with pytest.raises(ValueError, match="world_bounds"):
            _set_state(env, torch.tensor([0.0, 0.0, 1.5, 0.0]), torch.zeros(1))
        with pytest.raises(ValueError, match="desired_goal"):
            env.reset(TensorDict({"observation": torch.zeros(4)}), set_state=True)

    def test_step_before_reset(self):
        env = Slide1DEnv(seed=0)
        with pytest.raises(RuntimeError, match="reset"):
            env.step(TensorDict({"action": torch.zeros(1)}))

    def test_bad_seed(self):
        with pytest.raises(ValueError, match="seed must be an int or None"):
            Slide1DEnv(seed=1.5)

    @pytest.mark.parametrize("shape", [(4, 2), (4,), (4, 1, 1)])
    def test_wrongly_shaped_action(self, shape):
        # (4, 2) used to fail in a reshape ("shape '[4, 1]' is invalid for input of size 8"),
        # (4,) and (4, 1, 1) were silently reshaped
        env = Slide1DEnv(batch_size=(4,), seed=0)
        td = env.reset()
        td["action"] = torch.zeros(shape)
        expected = (
            rf"Expected an action of shape \(4, 1\) .* in 'action', got {re.escape(str(shape))}"
        )
        with pytest.raises(ValueError, match=expected):
            env.step(td)


class TestNonFiniteActions:
    @pytest.mark.parametrize(
        "value, match",
        [
            (math.nan, r"Non-finite action in 'action': 1 of 4 entries .*\(\[2, 0\]=nan\)"),
            (math.inf, r"1 of 4 entries .*\[2, 0\]=inf"),
            (-math.inf, r"\[2, 0\]=-inf"),
        ],
    )
    def test_raises_and_leaves_the_state_unchanged(self, value, match):
        # a NaN action used to give NaN observations that stayed NaN after the next step
        env, twin = Slide1DEnv(batch_size=(4,), seed=3), Slide1DEnv(batch_size=(4,), seed=3)
        td, td_twin = env.reset(), twin.reset()
        torch.testing.assert_close(td["observation"], td_twin["observation"])
        ones = torch.ones(4, 1)
        td = step_mdp(_step(env, td, ones))
        td_twin = step_mdp(_step(twin, td_twin, ones))
        bad = ones.clone()
        bad[2, 0] = value
        with pytest.raises(ValueError, match=match):
            _step(env, td, bad)
        got = _step(env, td, -ones)["next"]
        want = _step(twin, td_twin, -ones)["next"]
        assert torch.isfinite(got["observation"]).all()
        for key in ("observation", "step_count", "reward", "control", "contact"):
            torch.testing.assert_close(got[key], want[key], rtol=0, atol=0)

    def test_partial_step_checks_only_the_stepping_envs(self):
        env = Slide1DEnv(batch_size=(3,), seed=0)
        td = env.reset()
        td["action"] = torch.tensor([[0.5], [math.nan], [0.5]])
        td["_step"] = torch.tensor([True, False, True])
        out = env._step(td)  # the sub-env with the NaN does not step
        assert torch.isfinite(out["observation"]).all()
        assert out["step_count"].squeeze(-1).tolist() == [1, 0, 1]
        td["_step"] = torch.tensor([True, True, False])
        with pytest.raises(ValueError, match=r"1 of 3 entries .*\[1, 0\]=nan"):
            env._step(td)
