"""Smoke runs of examples/cai_ddpg_her.py: every variant, resume, and the bad-input errors."""

from __future__ import annotations

import importlib.util
import json
import math
import sys
import warnings
from pathlib import Path

import pytest
import torch
from torchrl.testing.mocking_classes import ContinuousActionVecMockEnv

from torchrl_oc.utils import ProgressLog

_PATH = Path(__file__).resolve().parents[2] / "examples" / "cai_ddpg_her.py"
_spec = importlib.util.spec_from_file_location("cai_ddpg_her", _PATH)
example = importlib.util.module_from_spec(_spec)
sys.modules["cai_ddpg_her"] = example  # dataclasses look the module up
_spec.loader.exec_module(example)

# a small but complete configuration: warm-up, CAI model training and rescoring, updates, evals
SMALL = [
    "--env", "FetchPush", "--warmup-episodes", "4", "--eval-every", "10",
    "--eval-episodes", "2", "--updates-per-episode", "2", "--batch-size", "32",
    "--cai-train-every", "4", "--cai-multiplier-initial", "0.25", "--cai-multiplier", "0.1",
    "--cai-samples", "8", "--buffer-episodes", "40", "--cai-diagnostics-episodes", "1",
    "--no-progress",
]  # fmt: skip


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    threads = torch.get_num_threads()
    yield
    torch.set_num_threads(threads)


@pytest.mark.parametrize("variant", example.VARIANTS)
def test_smoke_run_of_every_variant(variant, tmp_path):
    logdir = tmp_path / variant
    summary = example.main(
        [*SMALL, "--variant", variant, "--episodes", "20", "--logdir", str(logdir)]
    )
    assert summary["episodes"] == 20 and summary["env_steps"] == 20 * 50
    assert summary["updates"] == (20 - 4) * 2
    rows = ProgressLog.read(logdir / "progress.csv")
    assert [r["episodes"] for r in rows] == [10, 20]
    assert list(rows[0]) == list(example.COLUMNS)
    assert all(0 <= r["success_rate"] <= 1 for r in rows)
    assert (logdir / "progress.png").exists() and (logdir / "checkpoint" / "state.pt").exists()
    if variant in example.CAI_VARIANTS:
        # trained after episode 4, then every 4 episodes, and the buffer is rescored each time
        assert [h["episode"] for h in summary["cai_history"]] == [3, 7, 11, 15, 19]
        assert summary["cai_history"][-1]["rescored"] == 20 * 50
        assert all(r["mean_cai"] == r["mean_cai"] for r in rows)  # not NaN
        calls = ProgressLog.read(logdir / "cai_calls.csv")  # one row per model-training call
        assert [r["episode"] for r in calls] == [3, 7, 11, 15, 19]
        assert [r["model_steps"] for r in calls] == [
            sum(h["steps"] for h in summary["cai_history"][: i + 1]) for i in range(5)
        ]
        assert all(0 <= r["auc"] <= 1 and 0 <= r["buffer_object_moved"] <= 1 for r in calls)
        assert all(math.isfinite(r["held_out_nll"]) for r in calls)
        assert [r["buffer_episodes"] for r in calls] == [4, 8, 12, 16, 20]
    else:
        assert summary["cai_history"] == []
        assert not (logdir / "cai_calls.csv").exists()


def _final_state(logdir: Path):
    state = torch.load(logdir / "checkpoint" / "state.pt", weights_only=False)
    return state["agent"]["loss"], state["run"]


@pytest.mark.parametrize("variant", ["all", "per"])
def test_resume_continues_exactly(variant, tmp_path):
    args = [*SMALL, "--variant", variant, "--eval-every", "4", "--checkpoint-every", "4"]
    straight, split = tmp_path / "straight", tmp_path / "split"
    example.main([*args, "--episodes", "8", "--logdir", str(straight)])
    example.main([*args, "--episodes", "4", "--logdir", str(split)])  # "killed" after 4
    example.main([*args, "--episodes", "8", "--logdir", str(split), "--resume"])
    (loss_a, run_a), (loss_b, run_b) = _final_state(straight), _final_state(split)
    for key in loss_a:
        assert torch.equal(loss_a[key], loss_b[key]), key  # same batches and same actions
    assert run_a["episodes"] == run_b["episodes"] == 8

    def evaluations(run):  # what was measured, not when
        return [{k: repr(v) for k, v in row.items() if k != "wall_time_s"} for row in run["rows"]]

    assert evaluations(run_a) == evaluations(run_b)
    if variant == "all":  # the checks after each model call: the same rows, none twice

        def calls(logdir):
            rows = ProgressLog.read(logdir / "cai_calls.csv")
            return [{k: v for k, v in r.items() if not k.endswith("_s")} for r in rows]

        assert [r["episode"] for r in calls(split)] == [3, 7]
        assert calls(straight) == calls(split)


def test_bad_input_is_refused_before_anything_is_written(tmp_path):
    with pytest.raises(SystemExit):
        example.parse_config(["--variant", "nope"])
    with pytest.raises(SystemExit):
        example.parse_config(["--env", "Slide1D"])
    with pytest.raises(SystemExit):
        example.parse_config(["--target-update", "never"])
    with pytest.raises(SystemExit):
        example.parse_config(["--cai-variance-head", "diagonal"])
    with pytest.raises(ValueError, match="needs a goal env with observation, achieved_goal"):
        example.check_goal_env(ContinuousActionVecMockEnv())
    logdir = tmp_path / "run"
    example.main([*SMALL, "--variant", "her", "--episodes", "4", "--logdir", str(logdir)])
    before = (logdir / "progress.csv").read_text()
    with pytest.raises(SystemExit, match="holds a run of another config.*variant"):
        example.main([*SMALL, "--variant", "all", "--episodes", "8", "--logdir", str(logdir),
                      "--resume"])  # fmt: skip
    with pytest.raises(SystemExit, match="already holds a run"):
        example.main([*SMALL, "--variant", "her", "--episodes", "4", "--logdir", str(logdir)])
    with pytest.raises(SystemExit, match="no checkpoint"):
        example.main([*SMALL, "--episodes", "4", "--logdir", str(tmp_path / "new"), "--resume"])
    assert (logdir / "progress.csv").read_text() == before
    assert json.loads((logdir / "config.json").read_text())["variant"] == "her"


def test_several_workers(tmp_path):
    logdir = tmp_path / "workers"
    summary = example.main(
        [*SMALL, "--variant", "all", "--episodes", "8", "--num-workers", "2", "--eval-every", "4",
         "--logdir", str(logdir)]
    )  # fmt: skip
    assert summary["episodes"] == 8 and summary["env_steps"] == 8 * 50
    state = torch.load(logdir / "checkpoint" / "state.pt", weights_only=False)
    assert state["agent"]["cai"]["episodes"] == 8
    assert [r["episodes"] for r in ProgressLog.read(logdir / "progress.csv")] == [4, 8]


@pytest.mark.parametrize("target_update", ["update", "episode"])
def test_target_update_timing(target_update, tmp_path):
    """Targets move after every DDPG update, or once after all updates of ``Agent.update``."""
    cfg = example.parse_config(
        [*SMALL, "--variant", "her", "--target-update", target_update, "--logdir", str(tmp_path)]
    )
    env = example.make_env(cfg.env)
    agent = example.Agent(cfg, env)
    agent.rb.extend(env.rollout(cfg.max_episode_steps, break_when_any_done=False).unsqueeze(0))
    env.close()

    def flat(params):
        return torch.cat([v.detach().flatten() for v in params.values(True, True)])

    target_before = flat(agent.loss.target_value_network_params)
    agent.update(3)
    online_after = flat(agent.loss.value_network_params)
    target_after = flat(agent.loss.target_value_network_params)
    assert not torch.allclose(online_after, target_before)  # the critic has learnt
    # one soft update with the final online weights, or three along the way
    once = cfg.polyak * target_before + (1 - cfg.polyak) * online_after
    assert torch.allclose(target_after, once) == (target_update == "episode")


@pytest.mark.parametrize("native_bf16", [False, True])
@pytest.mark.parametrize(
    "flags, train, score",
    [
        ([], "auto", "auto"),
        (["--cai-precision", "fp32"], None, "auto"),
        (["--cai-precision", "fp32", "--cai-score-precision", "bf16"], None, torch.bfloat16),
        (["--cai-precision", "bf16"], torch.bfloat16, torch.bfloat16),
        (["--cai-precision", "bf16", "--cai-score-precision", "fp32"], torch.bfloat16, None),
    ],
)
def test_training_and_scoring_precision(native_bf16, flags, train, score, tmp_path, monkeypatch):
    """auto is bf16 only where torch reports native bf16; explicit choices are honoured."""
    monkeypatch.setattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: native_bf16)
    auto = torch.bfloat16 if native_bf16 else None
    train, score = (auto if x == "auto" else x for x in (train, score))
    cfg = example.parse_config([*SMALL, "--variant", "all", *flags, "--logdir", str(tmp_path)])
    env = example.make_env(cfg.env)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # explicit bf16 on a host without it
        agent = example.Agent(cfg, env)
    env.close()
    assert agent.cai.autocast_dtype == train
    assert agent.cai.scorer.autocast_dtype == score
    assert agent.policy.scorer.autocast_dtype == score


def test_bad_precision_is_refused():
    for flag in ("--cai-precision", "--cai-score-precision"):
        with pytest.raises(SystemExit):
            example.parse_config([flag, "fp16"])


def test_a_run_saved_with_the_old_bf16_flags_resumes(tmp_path):
    """config.json of runs before --cai-precision holds cai_bf16 / cai_score_bf16: ignored."""
    logdir = tmp_path / "old"
    args = [*SMALL, "--variant", "her", "--eval-every", "4", "--checkpoint-every", "4"]
    example.main([*args, "--episodes", "4", "--logdir", str(logdir)])
    saved = json.loads((logdir / "config.json").read_text())
    for key in ("cai_precision", "cai_score_precision"):
        saved.pop(key)
    saved.update(cai_bf16="False", cai_score_bf16="False")
    (logdir / "config.json").write_text(json.dumps(saved))
    summary = example.main([*args, "--episodes", "8", "--logdir", str(logdir), "--resume"])
    assert summary["episodes"] == 8
    assert json.loads((logdir / "config.json").read_text())["cai_precision"] == "auto"


def test_results_collector_counts_a_float32_rate_as_reaching_its_level():
    """45 of 50 successes is stored as 0.8999999761581421: it reaches 0.9 (it was missed)."""
    path = Path(__file__).resolve().parents[2] / "benchmarks" / "cai_rl_results.py"
    spec = importlib.util.spec_from_file_location("cai_rl_results", path)
    results = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(results)
    rate = float(torch.tensor(45 / 50, dtype=torch.float32))
    assert rate < 0.9
    rows = [{"episodes": 100, "success_rate": 0.88}, {"episodes": 200, "success_rate": rate}]
    assert results.first_reaching(rows, 0.9) == 200
    assert results.first_reaching(rows, 0.95) is None


def _agent(tmp_path, *flags):
    cfg = example.parse_config([*SMALL, *flags, "--logdir", str(tmp_path)])
    torch.manual_seed(cfg.seed)
    env = example.make_env(cfg.env)
    env.set_seed(0)
    agent = example.Agent(cfg, env)
    episode = env.rollout(cfg.max_episode_steps, break_when_any_done=False)
    env.close()
    return cfg, agent, episode


@pytest.mark.parametrize("timing", ["next", "current"])
def test_bonus_timing(timing, tmp_path):
    """next: transition t gets C(s_{t+1}) (the paper); current: C(s_t) (the release)."""
    _, agent, episode = _agent(tmp_path, "--variant", "bonus", "--bonus-timing", timing)
    episode["cai_score"] = torch.linspace(0, 3, 50).unsqueeze(-1)
    episode["next", "cai_score"] = torch.linspace(3, 0, 50).unsqueeze(-1)
    agent.rb.extend(episode.unsqueeze(0))
    sample = agent.rb.sample()
    miss = torch.linalg.vector_norm(
        sample["next", "achieved_goal"] - sample["desired_goal"], dim=-1
    )
    task = -(miss > 0.05).float().unsqueeze(-1)
    score = sample["cai_score"] if timing == "current" else sample["next", "cai_score"]
    expected = (task + 0.2 * score.clamp(0, 2)).clamp(max=0)
    assert torch.allclose(sample["next", "reward"], expected)


@pytest.mark.parametrize("source", ["collected", "replay"])
def test_normalizer_source(source, tmp_path):
    _, agent, episode = _agent(
        tmp_path, "--normalizer-source", source, "--normalizer-warmup-batches", "3"
    )
    agent.store(episode.unsqueeze(0))
    stored = 50 if source == "collected" else 0
    assert float(agent.obs_norm.count) == stored
    agent.update(2)
    # replay: 3 warm-up batches before the first update, then every update's batch (32 each)
    assert float(agent.obs_norm.count) == (stored if source == "collected" else 5 * 32)
    assert float(agent.goal_norm.count) == (2 * stored if source == "collected" else 5 * 32)
    agent.update(1)  # no second warm-up
    assert float(agent.obs_norm.count) == (stored if source == "collected" else 6 * 32)


def test_xavier_init(tmp_path):
    _, agent, _ = _agent(tmp_path, "--init", "xavier")
    _, default, _ = _agent(tmp_path, "--init", "torchrl")
    for net in (agent.loss.actor_network, agent.loss.value_network):
        layers = [m for m in net.modules() if isinstance(m, torch.nn.Linear)]
        assert len(layers) == 4
        for layer in layers:
            bound = math.sqrt(6 / (layer.in_features + layer.out_features))
            assert torch.all(layer.bias == 0) and layer.weight.abs().max() <= bound
    assert any(
        bool((m.bias != 0).any())
        for m in default.loss.actor_network.modules()
        if isinstance(m, torch.nn.Linear)
    )
    # the targets start from the initialised weights
    online = agent.loss.value_network_params.flatten_keys()
    target = agent.loss.target_value_network_params.flatten_keys()
    assert all(torch.equal(online[k], target[k]) for k in online.keys())


def test_separate_optimizers_step_the_critic_first(tmp_path):
    """The critic's step is the fused one's; the actor's loss then sees the updated critic."""
    agents = {}
    for mode in ("fused", "separate"):
        _, agent, episode = _agent(tmp_path, "--optimizers", mode)
        agent.store(episode.unsqueeze(0))
        agent.update(1)
        agents[mode] = agent
    fused, separate = agents["fused"], agents["separate"]
    assert len(fused.optimizers) == 1 and len(separate.optimizers) == 2

    def flat(params):
        return torch.cat([v.detach().flatten() for v in params.values(True, True)])

    assert torch.allclose(
        flat(fused.loss.value_network_params), flat(separate.loss.value_network_params)
    )
    assert not torch.allclose(
        flat(fused.loss.actor_network_params), flat(separate.loss.actor_network_params)
    )
    state = separate.state_dict()
    _, fresh, _ = _agent(tmp_path, "--optimizers", "separate")
    fresh.load_state_dict(state)
    assert fresh.optimizers[1].state_dict()["state"].keys() == state["optimizer"][1]["state"].keys()
    with pytest.raises(ValueError, match="resume with the run's own --optimizers"):
        fused.load_state_dict(state)


def test_release_preset_runs_and_resumes_exactly(tmp_path):
    cfg = example.parse_config(["--preset", "release", "--logdir", str(tmp_path)])
    assert (cfg.variant, cfg.bonus_timing, cfg.normalizer_source) == ("all", "current", "replay")
    assert (cfg.init, cfg.optimizers, cfg.cai_multiplier) == ("xavier", "separate", 2.0)
    args = ["--preset", "release", *SMALL, "--eval-every", "4", "--checkpoint-every", "4"]
    args += ["--normalizer-warmup-batches", "2"]
    straight, split = tmp_path / "straight", tmp_path / "split"
    example.main([*args, "--episodes", "8", "--logdir", str(straight)])
    example.main([*args, "--episodes", "4", "--logdir", str(split)])
    example.main([*args, "--episodes", "8", "--logdir", str(split), "--resume"])
    (loss_a, run_a), (loss_b, run_b) = _final_state(straight), _final_state(split)
    for key in loss_a:
        assert torch.equal(loss_a[key], loss_b[key]), key
    assert run_a["rows"][-1]["success_rate"] == run_b["rows"][-1]["success_rate"]
    assert json.loads((straight / "config.json").read_text())["optimizers"] == "separate"


def test_a_non_finite_ddpg_loss_stops_the_run_at_its_last_checkpoint(tmp_path):
    """With lr 1e30 the first Adam step overflows the critic: the next loss is not finite."""
    logdir = tmp_path / "diverges"
    args = [*SMALL, "--variant", "per", "--checkpoint-every", "4", "--eval-every", "4"]
    with pytest.raises(SystemExit, match=r"episode 5 .*not finite.*update 2 of 2.*episode 4\)"):
        example.main([*args, "--episodes", "8", "--lr", "1e30", "--logdir", str(logdir)])
    state = torch.load(logdir / "checkpoint" / "state.pt", weights_only=False)
    assert state["run"]["episodes"] == 4  # the last good checkpoint is left as it was


def test_non_finite_losses_change_no_weights_or_priorities(tmp_path):
    for mode in ("fused", "separate"):
        _, agent, episode = _agent(tmp_path, "--variant", "per", "--optimizers", mode)
        agent.store(episode.unsqueeze(0))
        with torch.no_grad():  # a diverged critic
            params = agent.loss.value_network_params.flatten_keys()
            params[next(k for k in params.keys() if k.endswith("weight"))].fill_(float("inf"))
        weights = [p.detach().clone() for p in agent.loss.parameters()]
        priorities = [agent.rb.sampler._sum_tree[i] for i in range(50)]
        with pytest.raises(example.NonFiniteError, match="critic loss is not finite"):
            agent.update(2)
        assert all(_same(a, b.detach()) for a, b in zip(weights, agent.loss.parameters()))
        assert all(not o.state for o in agent.optimizers)  # no Adam step was taken
        assert [agent.rb.sampler._sum_tree[i] for i in range(50)] == priorities


def _same(a, b):
    return torch.equal(a, b) or bool(((a == b) | (a.isnan() & b.isnan())).all())
