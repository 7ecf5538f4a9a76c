"""SubgoalComposer on the real env: cycling through sub-goals, skipping solved ones, metrics."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict

from torchrl_oc.smorl import SubgoalComposer, arm_subgoal, make_smorl_env


def passive(td):
    return td.set("action", torch.zeros(2))


def _current_and_goal(td):
    """Sub-goal 0: puck 0 where it is now (solved); sub-goal 1: puck 1 at its goal."""
    slots = td["slots"]
    where = torch.stack([slots["where"][1], td["desired_goal"][1]])
    what = slots["what"][1:3].clone()
    return TensorDict(
        {"what": what, "where": where, "present": torch.ones(2, dtype=torch.bool)}, [2]
    )


def test_steps_through_subgoals_and_skips_solved_ones():
    env = make_smorl_env(2, max_episode_steps=100)
    env.set_seed(0)
    composer = SubgoalComposer(
        env,
        passive,
        _current_and_goal,
        horizon=20,
        max_steps=100,
        generator=torch.Generator().manual_seed(0),
    )
    stats = composer.run_episode()
    trace = composer.last_trace
    attempts = [(g, n) for g, n, solved in trace if not solved]
    skipped = [g for g, n, solved in trace if solved]
    assert attempts == [(1, 20)] * 5  # only the unsolved sub-goal is attempted, H steps each
    assert skipped and set(skipped) == {0} and all(n == 0 for g, n, s in trace if s)
    # cyclic: the solved sub-goal is visited (and skipped) between the attempts
    assert [g for g, _, _ in trace][:4] in ([0, 1, 0, 1], [1, 0, 1, 0])
    assert stats["steps"] == 100
    assert stats["final_distance"] == pytest.approx(stats["initial_distance"])  # nothing moved
    env.close()


def test_all_solved_ends_the_episode_and_evaluate_averages():
    env = make_smorl_env(2, max_episode_steps=100)
    env.set_seed(1)

    def already_there(td):
        slots = td["slots"][1:]
        return TensorDict(
            {"what": slots["what"], "where": slots["where"], "present": slots["present"]}, [2]
        )

    composer = SubgoalComposer(env, passive, already_there, horizon=20)
    assert composer.run_episode()["steps"] == 0 and composer.last_trace == []
    gt = env.transform[0]
    push = lambda td: td.set("action", torch.tensor([1.0, 0.0]))  # noqa: E731  (drive +x)
    composer = SubgoalComposer(env, push, gt.goal_slots, horizon=20)
    stats = composer.evaluate(1)
    assert stats["eval_episodes"] == 1 and stats["mean_steps"] == 100
    assert 0 <= stats["success_rate"] <= 1
    passive_composer = SubgoalComposer(env, passive, gt.goal_slots, horizon=20)
    passive_stats = passive_composer.evaluate(3)
    assert passive_stats["avg_final_distance"] == pytest.approx(passive_stats["passive_distance"])
    finals = torch.tensor([r["final_distance"] for r in passive_composer.last_episodes])
    assert len(finals) == 3 and finals.std() > 0  # three different episodes
    assert passive_stats["final_distance_sem"] == pytest.approx(float(finals.std()) / 3**0.5)
    assert math.isnan(passive_composer.evaluate(1)["final_distance_sem"])
    with pytest.raises(ValueError, match="horizon must be a positive int"):
        SubgoalComposer(env, passive, gt.goal_slots, horizon=0)
    env.close()


def test_last_states_follow_the_attempts():
    env = make_smorl_env(2, max_episode_steps=60)
    env.set_seed(2)
    gt = env.transform[0]
    push = lambda td: td.set("action", torch.tensor([0.0, 1.0]))  # noqa: E731  (drive +y)
    composer = SubgoalComposer(env, push, gt.goal_slots, horizon=20)
    stats = composer.run_episode()
    states = composer.last_states
    assert len(states) == len(composer.last_trace) + 1
    distances = [state["object_distance"] for state in states]
    assert all(d.shape == (2,) for d in distances)
    assert distances[0].mean().item() == pytest.approx(stats["initial_distance"])
    assert distances[-1].mean().item() == pytest.approx(stats["final_distance"])
    env.close()


@pytest.mark.parametrize("stop_when_solved", [True, False])
def test_an_attempt_stops_when_solved_or_runs_its_horizon(stop_when_solved):
    env = make_smorl_env(1, max_episode_steps=100)
    env.set_seed(3)

    def arm_nearby(td):  # one sub-goal: the arm 8 cm along +x
        arm = td["slots"][:1]
        where = arm["where"] + torch.tensor([0.08, 0.0])
        return TensorDict({"what": arm["what"], "where": where, "present": arm["present"]}, [1])

    def reach(td):  # proportional control of the arm towards the goal's where
        error = td["goal", "where"] - td["slots", "where"][0]
        return td.set("action", (10 * error).clamp(-1, 1))

    composer = SubgoalComposer(
        env, reach, arm_nearby, horizon=20, stop_when_solved=stop_when_solved
    )
    stats = composer.run_episode()
    ((goal, taken, skipped),) = composer.last_trace
    assert goal == 0 and not skipped
    if stop_when_solved:
        assert 1 <= taken < 20 and stats["steps"] == taken  # solved, so the episode ended
    else:
        assert taken == 20 and stats["steps"] == 20  # held for H steps, then found solved
    env.close()


def test_authors_protocol_holds_every_attempt_and_adds_the_arm():
    """Pucks + the hand's start pose, H steps per attempt, at most 2 (N + 1) - 1 attempts."""
    env = make_smorl_env(2)  # max_episode_steps (2 (2 + 1) - 1) x 20 = 100
    env.set_seed(0)
    gt = env.transform[0]
    composer = SubgoalComposer(
        env,
        passive,
        gt.goal_slots,
        horizon=20,
        protocol="authors",
        start_subgoals_fn=arm_subgoal,
        generator=torch.Generator().manual_seed(0),
    )
    assert composer.stop_when_solved is False
    for _ in range(3):
        stats = composer.run_episode()
        attempts = [(g, n) for g, n, skipped in composer.last_trace if not skipped]
        skipped = {g for g, _, s in composer.last_trace if s}
        assert [n for _, n in attempts] == [20] * 5 and stats["steps"] == 100
        assert skipped <= {2}  # only the arm (sub-goal 2, where it starts) is ever solved
        goals = [g for g, _, _ in composer.last_trace]
        assert all((b - a) % 3 == 1 for a, b in zip(goals, goals[1:]))  # cyclic
        assert len(composer.last_prev_states) == len(composer.last_trace)
        assert len(composer.last_states) == len(composer.last_trace) + 1
    env.close()


def test_authors_protocol_ends_when_the_skips_come_back_to_the_last_attempt():
    env = make_smorl_env(2, max_episode_steps=100)
    for seed in range(4):
        env.set_seed(seed)
        composer = SubgoalComposer(
            env,
            passive,
            _current_and_goal,  # sub-goal 0 solved, 1 not; 2: the arm, solved
            horizon=20,
            protocol="authors",
            start_subgoals_fn=arm_subgoal,
            generator=torch.Generator().manual_seed(seed),
        )
        stats = composer.run_episode()
        trace = composer.last_trace
        # the last attempt is the unsolved sub-goal; then 2 and 0 are skipped back round to it
        assert trace[-3:] == [(1, 20, False), (2, 0, True), (0, 0, True)]
        assert all(n == 20 for _, n, s in trace if not s)  # no early stop, solved or not
        assert stats["steps"] in (20, 40) and stats["steps"] == 20 * sum(not s for *_, s in trace)
    env.close()


def test_protocol_options_are_checked():
    env = make_smorl_env(1)
    gt = env.transform[0]
    for kwargs, match in (
        ({"protocol": "paper"}, "Unknown protocol"),
        ({"protocol": "authors", "stop_when_solved": True}, "gives every attempt"),
        ({"start_subgoals_fn": arm_subgoal}, "use it with protocol='authors'"),
    ):
        with pytest.raises(ValueError, match=match):
            SubgoalComposer(env, passive, gt.goal_slots, **kwargs)
    env.close()
