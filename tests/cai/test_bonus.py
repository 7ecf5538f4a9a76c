"""Tests for torchrl_oc.cai.bonus.CAIRewardBonus."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import Compose, TransformedEnv
from torchrl.testing.mocking_classes import ContinuousActionVecMockEnv

from torchrl_oc.cai.bonus import CAIRewardBonus
from torchrl_oc.data import GoalReachedReward, HERReplayBuffer


def _data(*batch, seed=0, reward=None):
    g = torch.Generator().manual_seed(seed)
    score = torch.randn(*batch, 1, generator=g) * 3  # negative, small and above c_max
    if reward is None:
        reward = -(torch.rand(*batch, 1, generator=g) < 0.7).float()  # sparse -1 / 0
    return TensorDict({"next": {"reward": reward, "cai_score": score}}, batch)


def test_arithmetic_and_clipping_defaults():
    td = _data(1000)
    r, c = td["next", "reward"].clone(), td["next", "cai_score"].clone()
    out = CAIRewardBonus()(td.clone())["next", "reward"]
    expected = torch.minimum(r + 0.2 * torch.clamp(c, 0.0, 2.0), torch.zeros(()))
    torch.testing.assert_close(out, expected, rtol=0, atol=0)
    # every branch of the clipping is exercised by this data
    assert (c < 0).any() and (c > 2).any() and ((c > 0) & (c < 2)).any()
    assert ((r == 0) & (c > 0)).any()  # total clip active
    assert out.max() <= 0


def test_element_by_element():
    td = TensorDict(
        {
            "next": {
                "reward": torch.tensor([[-1.0], [-1.0], [-1.0], [0.0], [-1.0]]),
                "cai_score": torch.tensor([[-0.5], [0.5], [2.0], [1.0], [7.0]]),
            }
        },
        [5],
    )
    out = CAIRewardBonus(scale=0.5, c_max=3.0, clip_max=None)(td.clone())["next", "reward"]
    # -1 + 0.5 * clip(c, 0, 3)
    torch.testing.assert_close(out.squeeze(-1), torch.tensor([-1.0, -0.75, 0.0, 0.5, 0.5]))
    out = CAIRewardBonus(scale=0.5, c_max=3.0, clip_max=-0.25)(td.clone())["next", "reward"]
    torch.testing.assert_close(out.squeeze(-1), torch.tensor([-1.0, -0.75, -0.25, -0.25, -0.25]))
    out = CAIRewardBonus(scale=1.0, c_max=None, clip_max=None)(td.clone())["next", "reward"]
    torch.testing.assert_close(out.squeeze(-1), torch.tensor([-1.0, -0.5, 1.0, 1.0, 6.0]))


def test_zero_scale_is_identity_below_clip():
    td = _data(100)
    out = CAIRewardBonus(scale=0.0)(td.clone())
    assert torch.equal(out["next", "reward"], td["next", "reward"])


def test_schedule_counter():
    td = _data(50)
    r, c = td["next", "reward"], td["next", "cai_score"]
    bonus = CAIRewardBonus(scale=lambda step: min(1.0, step / 10), clip_max=None)
    assert bonus.num_steps == 0 and bonus.current_scale() == 0.0
    torch.testing.assert_close(bonus(td.clone())["next", "reward"], r)
    bonus.step()
    bonus.step(4)
    assert bonus.num_steps == 5 and bonus.current_scale() == 0.5
    torch.testing.assert_close(bonus(td.clone())["next", "reward"], r + 0.5 * c.clamp(0, 2))
    bonus.num_steps = 100
    torch.testing.assert_close(bonus(td.clone())["next", "reward"], r + c.clamp(0, 2))
    # the counter is part of the state (checkpointed with the replay buffer's transforms)
    other = CAIRewardBonus(scale=lambda step: min(1.0, step / 10), clip_max=None)
    other.load_state_dict(bonus.state_dict())
    assert other.num_steps == 100


def test_float_scale_ignores_counter():
    td = _data(20)
    bonus = CAIRewardBonus(scale=0.3)
    before = bonus(td.clone())["next", "reward"]
    bonus.step(1000)
    assert torch.equal(bonus(td.clone())["next", "reward"], before)


def test_intrinsic_mode():
    td = _data(500)
    c = td["next", "cai_score"]
    out = CAIRewardBonus.intrinsic()(td.clone())["next", "reward"]
    torch.testing.assert_close(out, c.clamp(0, 10), rtol=0, atol=0)
    assert (c > 1).any()  # values above the default total clip 0 survive (no total clip)
    out = CAIRewardBonus(scale=0.5, c_max=1.0, intrinsic=True, clip_max=None)(td.clone())
    torch.testing.assert_close(out["next", "reward"], 0.5 * c.clamp(0, 1), rtol=0, atol=0)
    # no task reward needed in intrinsic mode
    no_reward = TensorDict({"next": {"cai_score": c.clone()}}, [500])
    out = CAIRewardBonus.intrinsic()(no_reward)
    torch.testing.assert_close(out["next", "reward"], c.clamp(0, 10))


@pytest.mark.parametrize("batch", [(), (7,), (2, 3, 4)])
def test_any_batch_shape(batch):
    td = _data(*batch, seed=1)
    r, c = td["next", "reward"], td["next", "cai_score"]
    out = CAIRewardBonus()(td.clone())["next", "reward"]
    assert out.shape == (*batch, 1)
    torch.testing.assert_close(out, (r + 0.2 * c.clamp(0, 2)).clamp(max=0))


def test_score_without_trailing_dim_and_custom_keys():
    g = torch.Generator().manual_seed(2)
    td = TensorDict(
        {"r": -torch.ones(3, 4, 1), "cai": {"score": torch.rand(3, 4, generator=g) * 4}}, [3, 4]
    )
    out = CAIRewardBonus(score_key=("cai", "score"), reward_key="r", clip_max=None)(td.clone())
    expected = -1 + 0.2 * td["cai", "score"].clamp(0, 2).unsqueeze(-1)
    torch.testing.assert_close(out["r"], expected)


def test_in_replay_buffer_leaves_storage_unchanged():
    td = _data(200, seed=3)
    rb = TensorDictReplayBuffer(
        storage=LazyTensorStorage(500),
        transform=CAIRewardBonus(clip_max=None),
        batch_size=64,
        generator=torch.Generator().manual_seed(0),
    )
    rb.extend(td)
    stored_before = rb.storage[:200].clone()
    sample, info = rb.sample(return_info=True)
    idx = info["index"]
    r, c = td["next", "reward"][idx], td["next", "cai_score"][idx]
    torch.testing.assert_close(sample["next", "reward"], r + 0.2 * c.clamp(0, 2))
    assert not torch.equal(sample["next", "reward"], r)  # the sample changed
    assert (stored_before == rb.storage[:200]).all()  # the storage did not
    assert torch.equal(rb.storage[:200]["next", "reward"], td["next", "reward"])
    # reading the whole buffer through rb[:] also transforms a copy only
    torch.testing.assert_close(
        rb[:]["next", "reward"], td["next", "reward"] + 0.2 * td["next", "cai_score"].clamp(0, 2)
    )
    assert torch.equal(rb.storage[:200]["next", "reward"], td["next", "reward"])


def test_inside_compose_in_replay_buffer():
    td = _data(100, seed=4)
    rb = TensorDictReplayBuffer(
        storage=LazyTensorStorage(100), transform=Compose(CAIRewardBonus()), batch_size=16
    )
    rb.extend(td)
    sample, info = rb.sample(return_info=True)
    idx = info["index"]
    expected = (td["next", "reward"][idx] + 0.2 * td["next", "cai_score"][idx].clamp(0, 2)).clamp(
        max=0
    )
    torch.testing.assert_close(sample["next", "reward"], expected)


def test_after_her_relabelling():
    """Under our HER buffer the bonus is added to the relabelled reward, not overwritten."""
    g = torch.Generator().manual_seed(5)
    n = 100
    ag = torch.randn(n, 3, generator=g) * 0.03  # close to each other: some relabels succeed
    done = torch.zeros(n, 1, dtype=torch.bool)
    done[9::10] = True
    data = TensorDict(
        {
            "achieved_goal": ag,
            "desired_goal": torch.ones(n, 3),  # never reached: the stored reward is always -1
            "next": {
                "achieved_goal": ag + 0.001,
                "desired_goal": torch.ones(n, 3),
                "reward": -torch.ones(n, 1),
                "done": done,
                "cai_score": torch.rand(n, 1, generator=g) * 3,
            },
        },
        [n],
    )
    reward_fn = GoalReachedReward(0.05)
    rb = HERReplayBuffer(
        reward_fn,
        her_ratio=1.0,
        storage=LazyTensorStorage(n),
        transform=CAIRewardBonus(clip_max=None),
        batch_size=256,
        generator=torch.Generator().manual_seed(0),
    )
    rb.extend(data)
    batch = rb.sample()
    relabelled = reward_fn(batch)
    assert (relabelled == 0).any()  # relabelling changed rewards
    expected = relabelled + 0.2 * batch["next", "cai_score"].clamp(0, 2)
    torch.testing.assert_close(batch["next", "reward"], expected)
    assert torch.equal(rb.storage[:]["next", "reward"], -torch.ones(n, 1))


def test_errors():
    with pytest.raises(ValueError, match="c_max must be a finite number >= 0"):
        CAIRewardBonus(c_max=-1.0)
    with pytest.raises(ValueError, match="scale must be a finite number >= 0"):
        CAIRewardBonus(scale=-0.1)
    with pytest.raises(ValueError, match="clip_max must be a finite number"):
        CAIRewardBonus(clip_max=float("nan"))
    td = _data(10)
    missing = TensorDict({"next": {"reward": torch.zeros(10, 1)}}, [10])
    with pytest.raises(KeyError, match=r"\('next', 'cai_score'\).*CAIScorer.*observation_key"):
        CAIRewardBonus()(missing)
    with pytest.raises(KeyError, match="reward key 'rew'"):
        CAIRewardBonus(reward_key="rew")(td.clone())
    bad = td.clone()
    bad["next", "cai_score"] = torch.zeros(10, 3)
    with pytest.raises(ValueError, match=r"shape \(10, 3\).*must match"):
        CAIRewardBonus()(bad)
    bad = td.clone()
    bad["next", "cai_score"][3] = float("nan")
    reward_before = bad["next", "reward"].clone()
    with pytest.raises(ValueError, match="NaN or inf"):
        CAIRewardBonus()(bad)
    assert torch.equal(bad["next", "reward"], reward_before)  # nothing half-written
    bonus = CAIRewardBonus(scale=lambda step: -1.0)
    with pytest.raises(ValueError, match="schedule's value at step 0 must be"):
        bonus(td.clone())
    with pytest.raises(ValueError, match="non-negative int"):
        bonus.step(-1)


def test_env_use_is_refused():
    env = TransformedEnv(ContinuousActionVecMockEnv(), CAIRewardBonus())
    with pytest.raises(RuntimeError, match="replay-buffer transform"):
        env.rollout(2)
