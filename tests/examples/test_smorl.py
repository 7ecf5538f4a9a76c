"""Smoke runs of examples/smorl.py (as a script): each mode, exact resume, the bad-input errors;
and the pieces of torchrl_oc.smorl it composes (config, agent, envs, evaluation)."""

from __future__ import annotations

import dataclasses
import json
import os
import re
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from torchrl_oc.smorl import (
    SMORLAgent,
    SMORLEvaluator,
    UniformGoalBox,
    attempt_stats,
    init_networks,
    load_run_agent,
    make_flat_env,
    pretrain_data,
    summarize,
    train_env_factory,
)
from torchrl_oc.smorl import parse_config as parse_smorl_config
from torchrl_oc.smorl.config import chain_subgoals, episode_steps, permanence
from torchrl_oc.utils import ProgressLog, precision
from torchrl_oc.utils.cli import load_presets

_ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = _ROOT / "examples" / "smorl.py"
PRESETS = load_presets(_ROOT / "examples" / "presets" / "smorl")


def parse_config(argv):
    """The example's parser: the library's, with the example's presets."""
    return parse_smorl_config(argv, presets=PRESETS)


def run_example(argv, *, fails: bool = False) -> dict | str:
    """``python examples/smorl.py ARGV`` in a subprocess (one torch thread): its
    ``summary.json``, or with ``fails=True`` its stderr (it must exit with an error)."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MUJOCO_GL": "egl"}
    out = subprocess.run(
        [sys.executable, str(EXAMPLE), *map(str, argv)],
        capture_output=True,
        text=True,
        env=env,
        cwd=_ROOT,
    )
    if fails:
        assert out.returncode != 0, out.stdout[-2000:]
        return out.stderr
    assert out.returncode == 0, out.stderr[-4000:]
    logdir = Path(argv[argv.index("--logdir") + 1])
    return json.loads((logdir / "summary.json").read_text())


# small but complete: pre-training fit, warm-up, updates with relabelling, evaluations, checkpoint
SMALL = [
    "--n-objects", "1", "--warmup-steps", "40", "--pretrain-steps", "100", "--eval-every", "40",
    "--eval-episodes", "1", "--utd", "0.25", "--batch-size", "16", "--buffer-size", "1000",
    "--horizon", "10", "--flat-episode-steps", "20", "--num-cells", "32", "--flat-num-cells", "32",
    "--head-dim", "4", "--no-progress",
]  # fmt: skip


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    threads = torch.get_num_threads()
    yield
    torch.set_num_threads(threads)


# each run is a subprocess (about 10 s of imports on the shared cores): the rarer modes are slow
@pytest.mark.parametrize(
    "extra",
    [
        pytest.param(["--policy", "attention"], id="attention"),
        pytest.param(
            ["--policy", "attention", "--mode", "push", "--eval-n-objects", "2",
             "--learned-queries", "1"],
            id="attention-push-ood", marks=pytest.mark.slow,
        ),
        pytest.param(
            ["--policy", "flat", "--flat-depth", "2", "--flat-q-num-cells", "48", "--her-ratio",
             "0.4", "--flat-env-goal-ratio", "0.5"],
            id="flat-with-env-goals",
        ),
        pytest.param(
            ["--policy", "attention", "--aggregation", "concat"],
            id="concat-ablation", marks=pytest.mark.slow,
        ),
        pytest.param(
            ["--policy", "attention", "--hand-start", "random", "--chain-subgoals", "0",
             "--workspace", "reachable", "--goal-density", "per_object", "--eval-protocol",
             "authors"],
            id="random-hand-chained-reachable-per-object-goals-authors-eval",
        ),
    ],
)  # fmt: skip
def test_smoke_run_of_each_mode(extra, tmp_path):
    logdir = tmp_path / "run"
    summary = run_example([*SMALL, *extra, "--steps", "80", "--logdir", str(logdir)])
    assert summary["env_steps"] == 80
    assert summary["updates"] == (80 - 40) // 4
    rows = ProgressLog.read(logdir / "progress.csv")
    assert [r["env_steps"] for r in rows] == [40, 80]
    assert list(rows[0])[:6] == [
        "env_steps", "avg_final_distance", "passive_distance", "success_rate", "updates",
        "wall_time_s",
    ]  # fmt: skip
    assert all(0 <= r["success_rate"] <= 1 and r["passive_distance"] > 0 for r in rows)
    assert all(r["avg_final_distance"] >= 0 for r in rows)
    for name in ("progress.png", "config.json", "command.txt", "summary.json"):
        assert (logdir / name).exists()
    assert (logdir / "checkpoint" / "state.pt").exists()
    # the saved run loads back for evaluation: its config and the checkpoint's networks
    trained = torch.load(logdir / "checkpoint" / "state.pt", weights_only=False)["agent"]["loss"]
    cfg, agent, _ = load_run_agent(logdir, policy=None)
    assert cfg == parse_config([*SMALL, *extra, "--steps", "80", "--logdir", str(logdir)])
    for key, value in agent.loss.state_dict().items():
        torch.testing.assert_close(value, trained[key], rtol=0, atol=0, msg=key)
    if cfg.policy != "attention":
        with pytest.raises(ValueError, match="needs 'attention'"):
            load_run_agent(logdir)


def test_chain_subgoals_default_is_one_composition():
    cfg = parse_config(["--n-objects", "3", "--chain-subgoals", "0"])
    assert chain_subgoals(cfg) == 5  # 2 N - 1 attempts
    assert chain_subgoals(parse_config(["--chain-subgoals", "2"])) == 2


@pytest.mark.parametrize("workspace, box", [("reachable", (0.50, 0.70)), ("inset", (0.40, 0.60))])
def test_workspace_reaches_every_env(workspace, box):
    """Both non-default workspaces inset the rims; only reachable widens the gripper's box."""
    cfg = parse_config(["--workspace", workspace, "--policy", "flat"])
    env = make_flat_env(cfg, 2, 10)
    sim = env.base_env.sim
    np.testing.assert_allclose(sim.rim_range, (0.20, 0.30))
    np.testing.assert_allclose(sim.hand_high[:2] - sim.hand_low[:2], box)
    env.close()
    default = make_flat_env(parse_config([]), 2, 10)
    np.testing.assert_allclose(default.base_env.sim.rim_range, (0.25, 0.35))
    default.close()


def _final_state(logdir: Path):
    state = torch.load(logdir / "checkpoint" / "state.pt", weights_only=False)
    return state["agent"]["loss"], state["run"]


@pytest.mark.parametrize("policy", ["attention", pytest.param("flat", marks=pytest.mark.slow)])
def test_resume_continues_exactly(policy, tmp_path):
    args = [*SMALL, "--policy", policy, "--checkpoint-every", "40", "--warmup-steps", "20"]
    straight, split = tmp_path / "straight", tmp_path / "split"
    run_example([*args, "--steps", "80", "--logdir", str(straight)])
    run_example([*args, "--steps", "40", "--logdir", str(split)])  # "killed" after 40
    run_example([*args, "--steps", "80", "--logdir", str(split), "--resume"])
    (loss_a, run_a), (loss_b, run_b) = _final_state(straight), _final_state(split)
    for key in loss_a:
        assert torch.equal(loss_a[key], loss_b[key]), key  # same batches, goals and actions
    assert run_a["env_steps"] == run_b["env_steps"] == 80
    assert run_a["updates"] == run_b["updates"]

    def evaluations(run):  # what was measured, not when
        keep = ("env_steps", "avg_final_distance", "passive_distance", "success_rate", "updates")
        return [{k: repr(row[k]) for k in keep} for row in run["rows"]]

    assert evaluations(run_a) == evaluations(run_b)


def test_slot_permanence_reaches_the_slot_envs():
    cfg = parse_config(["--representation", "slots", "--encoder", "e.pt", "--alpha", "0.3",
                                "--slot-permanence", "5"])  # fmt: skip
    assert permanence(cfg) == {"slot_permanence": 5, "permanence_alpha": 0.3}
    assert permanence(parse_config([])) == {}


def test_bad_input_is_refused_before_anything_is_written(tmp_path):
    for argv in (
        ["--policy", "nope"],
        ["--representation", "pixels"],
        ["--n-objects", "5"],
        ["--policy", "flat", "--eval-n-objects", "2"],
        ["--representation", "slots"],  # no --encoder
        ["--relabel-original", "0.5"],  # shares no longer sum to 1
        ["--utd", "0"],
        ["--init-scale", "0"],
        ["--action-scale", "-0.1"],
        ["--warmup-policy", "scripted"],
        ["--aggregation", "sum"],
        ["--hand-start", "corner"],
        ["--chain-subgoals", "-1"],
        ["--workspace", "huge"],
        ["--goal-density", "per-puck"],
        ["--slot-presence", "all"],
        ["--slot-permanence", "3"],  # ground-truth slots are never occluded
        ["--slot-permanence", "-1"],
        ["--aggregation", "concat", "--policy", "flat"],
        ["--policy", "flat", "--flat-env-goal-ratio", "0.5"],  # + --her-ratio 0.8 > 1
        ["--policy", "flat", "--flat-depth", "0"],
        ["--aggregation", "concat", "--n-objects", "2", "--eval-n-objects", "3"],
    ):
        with pytest.raises(SystemExit):
            parse_config(argv)
    err = run_example(
        ["--representation", "slots", "--encoder", str(tmp_path / "missing.pt"), "--logdir",
         str(tmp_path / "never")], fails=True,
    )  # fmt: skip
    assert "ValueError" in err and "does not exist" in err
    assert not (tmp_path / "never").exists()
    logdir = tmp_path / "run"
    run_example([*SMALL, "--steps", "40", "--logdir", str(logdir)])
    before = (logdir / "progress.csv").read_text()
    other = [*SMALL, "--policy", "flat", "--steps", "80", "--logdir", logdir, "--resume"]
    assert re.search("holds a run of another config.*policy", run_example(other, fails=True))
    assert "already holds a run" in run_example(
        [*SMALL, "--steps", "40", "--logdir", logdir], fails=True
    )
    assert "no checkpoint" in run_example(
        [*SMALL, "--steps", "40", "--logdir", tmp_path / "new", "--resume"], fails=True
    )
    assert (logdir / "progress.csv").read_text() == before
    assert json.loads((logdir / "config.json").read_text())["policy"] == "attention"


@pytest.mark.slow  # spawning two worker processes takes ~1 min on the shared 2 cores
def test_several_workers(tmp_path):
    logdir = tmp_path / "workers"
    summary = run_example([*SMALL, "--steps", "80", "--num-workers", "2", "--logdir", str(logdir)])
    assert summary["env_steps"] == 80 and summary["episodes"] == 8
    assert [r["env_steps"] for r in ProgressLog.read(logdir / "progress.csv")] == [40, 80]


@pytest.mark.slow  # renders and encodes every step: ~1 min on the shared 2 cores
def test_smoke_run_with_a_slot_encoder(tmp_path):
    from torchrl_oc.modules import SlotAutoencoder, save_slot_model

    torch.manual_seed(0)
    encoder = save_slot_model(
        tmp_path / "slots32.pt", SlotAutoencoder.build(32, 3, slot_dim=8, hidden=8)
    )
    logdir = tmp_path / "visual"
    visual = [*SMALL, "--representation", "slots", "--encoder", str(encoder), "--steps", "40",
              "--solved-threshold", "0.2", "--logdir", str(logdir)]  # fmt: skip
    # an untrained encoder's masks are spread like the background: no object slot to make goals of
    err = run_example(visual, fails=True)
    assert re.search("finds no present slot.*--slot-presence area", err)
    assert not logdir.exists()
    summary = run_example([*visual, "--slot-presence", "area"])
    assert summary["env_steps"] == 40
    held = run_example([*visual[:-1], str(tmp_path / "held"), "--slot-presence", "area",
                         "--slot-permanence", "3"])  # fmt: skip
    assert held["env_steps"] == 40
    assert [r["env_steps"] for r in ProgressLog.read(logdir / "progress.csv")] == [40]
    # the replay buffer keeps the slots, not the images and masks (32 GB at the default size)
    stored = {p.name for p in (logdir / "checkpoint" / "replay_buffer").rglob("*")}
    assert "where" in stored or "where.memmap" in stored
    assert not {"pixels", "pixels.memmap", "mask", "mask.memmap"} & stored


@pytest.mark.slow  # inductor compiles C++ for the CPU: 1-2 min on the shared 2 cores
def test_compiled_loss_trains_like_eager(tmp_path):
    """``--compile`` keeps eager's RNG stream: the same run gives the same networks (float noise)."""
    states = []
    for flag in ("--no-compile", "--compile"):
        logdir = tmp_path / flag
        run_example(
            [*SMALL, "--policy", "attention", "--steps", "80", flag, "--logdir", str(logdir)]
        )
        states.append(_final_state(logdir)[0])
    eager, compiled = states
    assert eager.keys() == compiled.keys()
    # the key bias of the goal attention adds q . b_k to every slot's logit alike, so the softmax
    # cancels it: its gradient is 0 up to float noise, which Adam scales to lr-sized steps
    noise_only = {k for k in eager if k.endswith("attention.k_proj.bias")}
    assert len(noise_only) == 3  # actor, critic, target critic
    for key in eager.keys() - noise_only:
        torch.testing.assert_close(compiled[key], eager[key], rtol=1e-4, atol=1e-5, msg=key)


@pytest.mark.parametrize(
    "flags, stops, protocol",
    [
        ([], True, "ours"),
        (["--no-eval-stop-when-solved"], False, "ours"),
        (["--eval-protocol", "authors"], False, "authors"),
    ],
)
def test_evaluation_protocols_reach_the_composer(flags, stops, protocol):
    cfg = parse_config([*SMALL, "--policy", "attention", *flags])
    evaluator = SMORLEvaluator(cfg, SMORLAgent(cfg, pretrain_data(cfg)))
    assert evaluator.composer.stop_when_solved is stops
    assert evaluator.composer.protocol == protocol
    # the authors' protocol adds the hand's start pose (the ground-truth arm slot) as a sub-goal
    assert (evaluator.composer.start_subgoals_fn is not None) == (protocol == "authors")
    stats = evaluator(0)
    assert stats["mean_steps"] <= (2 * (1 + 1) - 1) * 10
    evaluator.close()


def _trace_state(distance, position, arm=(1.1, 0.75)):
    from tensordict import TensorDict

    position = torch.tensor(position)
    where = torch.cat([torch.tensor([arm]), position])
    return TensorDict(
        {
            "object_distance": torch.tensor(distance),
            "objects": TensorDict({"position": position}, [len(distance)]),
            "slots": TensorDict({"where": where}, [len(distance) + 1]),
        }
    )


def test_eval_trace_tells_knocked_off_pucks_from_drift():
    """Puck 1 sat at 4.9 cm and drifted to 5.1 cm (2 mm); puck 2 was pushed 4 cm away."""
    env = make_flat_env(parse_config([]), 3, 10)
    sim = env.base_env.sim
    before = _trace_state([0.2, 0.049, 0.01], [[1.2, 0.6], [1.3, 0.8], [1.4, 0.9]])
    prev = _trace_state([0.1, 0.051, 0.04], [[1.25, 0.6], [1.3, 0.802], [1.43, 0.9]])
    after = _trace_state([0.1, 0.051, 0.05], [[1.3, 0.6], [1.3, 0.802], [1.44, 0.9]])
    trace = [(0, 20, False), (1, 0, True)]
    rows = attempt_stats(trace, [before, after, after], [prev, after], 0.05, sim)
    assert len(rows) == 1 and rows[0]["goal"] == 0 and rows[0]["knocked_off"]
    knocked = {p["puck"]: p for p in rows[0]["solved_others"]}
    assert set(knocked) == {1, 2} and all(p["knocked_off"] for p in knocked.values())
    summary = summarize(rows, 0.05)["knocked_off_pucks"]
    assert summary["count"] == 2 and summary["drifted"] == 0.5 and summary["pushed_away"] == 0
    assert knocked[1]["speed"] == 0 and knocked[2]["speed"] == pytest.approx(0.01 / sim.dt, 1e-3)
    arm = attempt_stats([(3, 20, False)], [before, after], [prev], 0.05, sim)
    assert arm[0]["goal"] == "arm" and "goal_solved" not in arm[0]  # the authors' arm sub-goal
    env.close()


@pytest.mark.parametrize(
    "native, choice, dtype",
    [(True, "auto", torch.bfloat16), (False, "auto", None), (True, "fp32", None)],
)
def test_precision_follows_the_host(monkeypatch, native, choice, dtype):
    """``--precision auto`` (the default) autocasts to bf16 only where torch reports native bf16."""
    monkeypatch.setattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: native)
    cfg = parse_config([*SMALL, "--pretrain-steps", "20", "--precision", choice])
    assert parse_config([]).precision == "auto"
    assert SMORLAgent(cfg, pretrain_data(cfg)).autocast_dtype is dtype


def test_explicit_bf16_on_an_emulating_host_warns(monkeypatch):
    monkeypatch.setattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: False)
    monkeypatch.setattr(precision, "_WARNED", set())  # the warning is given once per process
    cfg = parse_config([*SMALL, "--pretrain-steps", "20", "--precision", "bf16"])
    with pytest.warns(RuntimeWarning, match="emulated"):
        agent = SMORLAgent(cfg, pretrain_data(cfg))
    assert agent.autocast_dtype is torch.bfloat16
    with pytest.raises(SystemExit):
        parse_config(["--precision", "fp16"])


def test_bf16_loss_is_fp32_and_close_to_fp32():
    """``--precision bf16`` runs the SAC loss under bf16 autocast; its loss and statistics stay
    fp32 and near the fp32 loss of the same parameters, batch and actor noise."""
    out = {}
    for choice in ("fp32", "bf16"):
        cfg = parse_config(
            [*SMALL, "--policy", "attention", "--n-objects", "2", "--precision", choice]
        )
        torch.manual_seed(0)  # the same networks
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # bf16 may be emulated here
            agent = SMORLAgent(cfg, pretrain_data(cfg))
        batch = _relabelled_batch(cfg, agent)
        torch.manual_seed(1)  # the same actor noise
        loss, terms = agent.loss_terms(batch)
        loss.backward()
        grad = torch.cat([p.grad.flatten() for p in agent.loss.parameters() if p.grad is not None])
        out[choice] = loss, terms, grad
    (loss32, terms32, grad32), (loss16, terms16, grad16) = out.values()
    assert loss16.dtype == terms16.dtype == torch.float32
    torch.testing.assert_close(terms16, terms32, rtol=0.1, atol=0.02)
    assert (grad16 - grad32).norm() < 0.2 * grad32.norm()
    assert not torch.equal(grad16, grad32)  # autocast did run in bf16


def test_non_finite_loss_stops_the_run_naming_the_last_good_checkpoint(tmp_path):
    """A NaN in the critic (as a diverged bf16 run's loss of 8e24 becomes) stops the run at its
    first update, with the env step and the checkpoint to resume from; nothing is overwritten."""
    logdir = tmp_path / "run"
    args = [*SMALL, "--checkpoint-every", "40", "--logdir", str(logdir)]
    run_example([*args, "--steps", "40"])  # the checkpoint at 40, before any update
    state_path = logdir / "checkpoint" / "state.pt"
    state = torch.load(state_path, weights_only=False)
    critic = [k for k in state["agent"]["loss"] if k.startswith("qvalue_network_params")]
    state["agent"]["loss"][critic[0]].fill_(float("nan"))
    torch.save(state, state_path)
    saved, progress = state_path.read_bytes(), (logdir / "progress.csv").read_text()
    message = run_example([*args, "--steps", "80", "--resume"], fails=True)
    assert "NonFiniteLossError" in message
    assert "non-finite SAC loss in update 1 of" in message and "loss_q=nan" in message
    assert "after env step 50" in message and "(env step 40)" in message
    assert str(logdir / "checkpoint") in message and "--resume" in message
    assert state_path.read_bytes() == saved
    assert (logdir / "progress.csv").read_text() == progress


def _relabelled_batch(cfg, agent):
    env = train_env_factory(cfg, agent)()
    env.set_seed(0)
    with torch.no_grad():
        agent.rb.extend(env.rollout(3 * episode_steps(cfg), agent.actor, break_when_any_done=False))
    env.close()
    agent.rb._rng.manual_seed(0)
    return agent.rb.sample()


def test_init_from_starts_with_another_runs_networks(tmp_path):
    """``--init-from``: a 2-object run starts from a 1-object run's networks (a curriculum), with
    its own buffer."""
    source = tmp_path / "one"
    run_example([*SMALL, "--policy", "attention", "--steps", "80", "--logdir", str(source)])
    trained = torch.load(source / "checkpoint" / "state.pt", weights_only=False)["agent"]["loss"]
    cfg = parse_config([*SMALL, "--policy", "attention", "--n-objects", "2"])
    agent = SMORLAgent(cfg, pretrain_data(cfg))
    assert init_networks(agent, source) == 80
    for key, value in agent.loss.state_dict().items():
        torch.testing.assert_close(value, trained[key], rtol=0, atol=0, msg=key)
    assert len(agent.rb) == 0
    target = tmp_path / "two"
    argv = [*SMALL, "--policy", "attention", "--n-objects", "2", "--steps", "40"]
    summary = run_example([*argv, "--init-from", str(source), "--logdir", str(target)])
    assert summary["init_from_env_steps"] == 80 and summary["env_steps"] == 40
    assert json.loads((target / "config.json").read_text())["init_from"] == str(source)


@pytest.mark.slow  # three more subprocess runs
def test_init_from_refuses_other_networks_before_writing(tmp_path):
    """Other network shapes or a folder without a checkpoint: refused before anything is written."""
    source = tmp_path / "one"
    run_example([*SMALL, "--policy", "attention", "--steps", "40", "--logdir", str(source)])
    argv = [*SMALL, "--policy", "attention", "--n-objects", "2", "--steps", "40"]
    for bad, match in (
        (["--num-cells", "16"], "networks do not fit"),
        (["--init-from", str(tmp_path / "missing")], "no checkpoint"),
    ):
        never = tmp_path / "never"
        err = run_example([*argv, "--init-from", source, *bad, "--logdir", never], fails=True)
        assert "ValueError" in err and match in err
        assert not never.exists()


def test_authors_preset_reaches_the_envs_goals_and_evaluation():
    cfg = parse_config(["--preset", "authors", "--pretrain-steps", "20", "--no-compile"])
    assert (cfg.eval_protocol, cfg.n_substeps, cfg.goal_density) == ("authors", 50, "uniform")
    agent = SMORLAgent(cfg, pretrain_data(cfg))
    assert isinstance(agent.density, UniformGoalBox)
    torch.testing.assert_close(agent.density.low, torch.tensor([1.175, 0.55]))
    torch.testing.assert_close(agent.density.high, torch.tensor([1.425, 0.95]))
    env = train_env_factory(cfg, agent)()
    assert env.base_env.sim.n_substeps == 50 and env.transform[-1].min_separation == 0.125
    np.testing.assert_allclose(env.base_env.object_range, (0.125, 0.20))
    env.close()
    for bad in (["--goal-density", "uniform", "--representation", "slots", "--encoder", "e.pt"],
                ["--goal-separation", "-0.1"], ["--n-substeps", "0"], ["--preset", "nope"]):  # fmt: skip
        with pytest.raises(SystemExit):
            parse_config(bad)


def test_every_preset_is_a_committed_run_with_its_options():
    """A preset (examples/presets/smorl/NAME.json) is named as its results folder and sets the
    options that run's config.json recorded."""
    results = _ROOT / "benchmarks" / "results" / "smorl"
    assert "authors" in PRESETS and len(PRESETS) >= 10
    for name, preset in PRESETS.items():
        cfg = parse_config(["--preset", name])
        assert preset["description"]
        (run,) = sorted((results / name).glob("seed*"))[:1]
        saved = json.loads((run / "config.json").read_text())
        for key, value in preset["config"].items():
            assert str(getattr(cfg, key)) == str(value)
            if key in saved:
                assert saved[key] == str(value), (name, key)


def test_every_config_field_has_help_text():
    from torchrl_oc.smorl import SMORLConfig
    from torchrl_oc.utils.cli import field_help

    for field in dataclasses.fields(SMORLConfig):
        assert field_help(SMORLConfig, field.name), field.name


# the budget of a preset smoke run: a few hundred env steps, tiny batches, no compile
PRESET_SMOKE = [
    "--steps", "200", "--warmup-steps", "100", "--pretrain-steps", "100", "--eval-every", "200",
    "--eval-episodes", "1", "--batch-size", "16", "--checkpoint-every", "0", "--no-compile",
    "--no-progress",
]  # fmt: skip


@pytest.mark.slow  # every preset for a few hundred env steps: ~1 min each, the visual ones more
@pytest.mark.parametrize("name", sorted(PRESETS))
def test_every_preset_runs(name, tmp_path):
    logdir = tmp_path / name
    summary = run_example(["--preset", name, *PRESET_SMOKE, "--logdir", logdir])
    assert summary["env_steps"] >= 200 and summary["updates"] > 0
    command = (logdir / "command.txt").read_text()
    assert f"--preset {name}" in command


def test_flat_baseline_takes_the_release_sac_networks_and_env_goals():
    """--flat-q-num-cells / --flat-depth size the flat critic and policy (the SMORL release's SAC
    baseline: 4 x 512 and 4 x 256), and --flat-env-goal-ratio relabels with env goals drawn once
    (GOAL_POOL_SIZE) from the env's goal distribution, inside the object area."""
    from torchrl_oc.smorl import GOAL_POOL_SIZE

    cfg = parse_config(
        ["--policy", "flat", "--n-objects", "2", "--pretrain-steps", "50", "--flat-depth", "4",
         "--flat-num-cells", "32", "--flat-q-num-cells", "64", "--her-ratio", "0.4",
         "--flat-env-goal-ratio", "0.5", "--workspace", "authors"]
    )  # fmt: skip
    pretrain = pretrain_data(cfg)
    agent = SMORLAgent(cfg, pretrain)

    def widths(module):
        return [m.out_features for m in module.modules() if isinstance(m, torch.nn.Linear)]

    assert widths(agent.actor) == [32, 32, 32, 32, 4]
    assert widths(agent.loss.qvalue_network) == [64, 64, 64, 64, 1]
    pool = agent.rb.goal_pool
    assert pool.shape == (GOAL_POOL_SIZE, 4) and agent.rb.goal_pool_ratio == 0.5
    low, high = pretrain["object_area"]
    xy = pool.reshape(-1, 2, 2)
    assert ((xy >= low) & (xy <= high)).all()
    assert torch.linalg.vector_norm(xy[:, 0] - xy[:, 1], dim=-1).min() > 0.08
    plain = SMORLAgent(parse_config(["--policy", "flat", "--n-objects", "2",
                                     "--pretrain-steps", "50"]), pretrain)  # fmt: skip
    assert plain.rb.goal_pool_ratio == 0.0
