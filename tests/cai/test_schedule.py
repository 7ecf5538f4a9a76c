"""Tests of torchrl_oc.cai.schedule.CAISchedule against the reference schedule."""

from __future__ import annotations

import pytest

from torchrl_oc.cai import RELEASE_MULTIPLIERS, CAISchedule


def test_reference_steps_per_call():
    schedule = CAISchedule.reference("active+bonus")
    calls = {e: schedule.at(e) for e in range(12000) if schedule.at(e)[0]}
    assert min(calls) == 199  # after the 200 warm-up episodes
    assert all((e + 1) % 100 == 0 for e in calls)  # then every 100 episodes
    assert calls[199] == (True, 40000, 0.0)  # 5000 new transitions x 8
    assert calls[299] == (True, 20000, 0.0)  # x 4 for active exploration with the bonus
    assert calls[1199] == (True, 20000, 0.0)
    assert calls[1299] == (True, 20000, 0.25)  # recent share from episode 1200 on
    assert calls[5199] == (True, 20000, 0.25)
    assert calls[5299] == (True, 5000, 0.25)  # x 1 from 5200 on
    assert max(calls) == 10199  # nothing from 10200 on
    assert schedule.total_steps(3000) == 600000
    released_all = CAISchedule.reference("all")  # pickandplace_cai_all.gin sets no multiplier
    assert released_all.at(299) == (True, 10000, 0.0)
    assert released_all.total_steps(3000) == 40000 + 28 * 10000


def test_reference_multiplier_per_variant():
    assert {v: CAISchedule.reference(v).multiplier for v in RELEASE_MULTIPLIERS} == {
        "prio": 2, "bonus": 2, "act": 2, "all": 2, "active+bonus": 4, "intrinsic": 4
    }  # fmt: skip
    assert CAISchedule.reference("act", multiplier=0.25).multiplier == 0.25
    with pytest.raises(ValueError, match="unknown CAI variant 'her'"):
        CAISchedule.reference("her")


def test_not_before_warmup_and_between_calls():
    schedule = CAISchedule(warmup_episodes=5, train_every=3, episode_len=10)
    assert [schedule.at(e)[0] for e in range(12)] == [
        False, False, False, False, True, False, False, True, False, False, True, False
    ]  # fmt: skip
    assert schedule.at(4)[1] == 3 * 10 * 8


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"warmup_episodes": 0}, "warmup_episodes must be a positive int"),
        ({"train_every": 2.5}, "train_every must be a positive int"),
        ({"multiplier": -1}, "multiplier must be >= 0"),
        ({"p_recent": 1.0}, r"p_recent must be in \[0, 1\)"),
    ],
)
def test_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        CAISchedule(**kwargs)
