"""MultiObjectRearrange(n_substeps=...): the control period, with resets unchanged."""

from __future__ import annotations

import pytest
import torch

from torchrl_oc.envs import make_env


def _env(**kwargs):
    return make_env("MultiObjectRearrange", n_objects=2, action_scale=0.1, **kwargs)


def _push(td):
    return td.set("action", torch.tensor([1.0, 0.3]))


@pytest.mark.parametrize("hand_start", ["fixed", "random"])
def test_resets_are_bit_exact_for_any_control_period(hand_start):
    fetch, sawyer = _env(hand_start=hand_start), _env(hand_start=hand_start, n_substeps=50)
    assert fetch.sim.n_substeps == 20 and sawyer.sim.n_substeps == 50
    assert sawyer.sim.dt == pytest.approx(0.1)  # the SMORL release's 50 x 2 ms
    for seed in (0, 1):
        fetch.set_seed(seed)
        sawyer.set_seed(seed)
        a, b = fetch.reset(), sawyer.reset()
        for key in ("observation", "objects", "desired_goal"):
            assert (a[key] == b[key]).all(), key
        # and after an episode's steps, the next reset is the same again
        fetch.rollout(3, _push)
        sawyer.rollout(3, _push)
    fetch.close()
    sawyer.close()


def test_a_longer_control_period_moves_the_gripper_closer_to_its_target():
    moved = {}
    for n in (20, 50):
        env = _env(n_substeps=n)
        env.set_seed(0)
        td = env.reset()
        start = td["observation"][:2].clone()
        td = env.step(td.set("action", torch.tensor([0.0, 1.0])))["next"]
        moved[n] = float((td["observation"][:2] - start).norm())
        env.close()
    assert moved[20] < moved[50] <= 0.1 + 1e-3  # the target is 0.1 m away


def test_n_substeps_is_checked():
    with pytest.raises(ValueError, match="n_substeps"):
        _env(n_substeps=0)
