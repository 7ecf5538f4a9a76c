"""torchrl_oc.cai.ddpg_her: the config, the agent and its options, on real Fetch episodes."""

from __future__ import annotations

import math
import warnings

import pytest
import torch
from torchrl.testing.mocking_classes import ContinuousActionVecMockEnv

from torchrl_oc.cai import ddpg_her
from torchrl_oc.cai.multi_seed import first_reaching
from torchrl_oc.envs import make_env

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


def test_bad_input_is_refused():
    for argv in (["--variant", "nope"], ["--env", "Slide1D"], ["--target-update", "never"],
                 ["--cai-variance-head", "diagonal"], ["--cai-diagnostics-episodes", "-1"],
                 ["--preset", "nope"], ["--episodes", "0"],
                 ["--cai-rescore-latest-episodes", "-1"], ["--cai-full-rescore-every", "0"],
                 ["--cai-full-rescore-every", "4"]):  # fmt: skip
        with pytest.raises(SystemExit):
            ddpg_her.parse_config(argv)
    with pytest.raises(ValueError, match="needs a goal env with observation, achieved_goal"):
        ddpg_her.check_goal_env(ContinuousActionVecMockEnv())


def test_every_option_has_help_text_and_presets_name_results():
    import dataclasses
    import json
    from pathlib import Path

    from torchrl_oc.utils.cli import field_help

    for field in dataclasses.fields(ddpg_her.Config):
        assert field_help(ddpg_her.Config, field.name), field.name
    results = Path(__file__).resolve().parents[2] / "benchmarks" / "results" / "cai_rl"
    for path in ddpg_her.PRESETS.glob("*.json"):
        preset = json.loads(path.read_text())
        ddpg_her.parse_config(["--preset", path.stem])  # every preset parses
        assert preset["description"]
        if path.stem != "release":  # a headline result: its results folder exists
            assert (results / "FetchPickAndPlace" / path.stem).is_dir(), path.stem


def test_every_preset_reproduces_its_runs_options():
    """Each preset's config is the one its committed runs ran with (options a run predates:
    the value such runs had, LEGACY_DEFAULTS), so that changing a default cannot change what a
    preset reproduces."""
    import dataclasses
    import json
    from pathlib import Path

    results = Path(__file__).resolve().parents[2] / "benchmarks" / "results" / "cai_rl"
    free = set(ddpg_her.RESUMABLE) | {"seed", "logdir", "preset", "threads"}
    checked = 0
    for path in sorted(ddpg_her.PRESETS.glob("*.json")):
        cfg = dataclasses.asdict(ddpg_her.parse_config(["--preset", path.stem]))
        for run in sorted((results / "FetchPickAndPlace" / path.stem).glob("seed*/config.json")):
            saved = json.loads(run.read_text())
            differ = {
                k: (saved.get(k, ddpg_her.LEGACY_DEFAULTS.get(k)), str(v))
                for k, v in cfg.items()
                if k not in free and saved.get(k, ddpg_her.LEGACY_DEFAULTS.get(k, str(v))) != str(v)
            }
            assert not differ, (path.stem, run.parent.name, differ)
            checked += 1
    assert checked >= 10


@pytest.mark.parametrize("target_update", ["update", "episode"])
def test_target_update_timing(target_update, tmp_path):
    """Targets move after every DDPG update, or once after all updates of ``Agent.update``."""
    cfg = ddpg_her.parse_config(
        [*SMALL, "--variant", "her", "--target-update", target_update, "--logdir", str(tmp_path)]
        + ["--normalizer-source", "collected"]  # the normalisers then stay put during updates
    )
    env = make_env(cfg.env)
    agent = ddpg_her.Agent(cfg, env)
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
    cfg = ddpg_her.parse_config([*SMALL, "--variant", "all", *flags, "--logdir", str(tmp_path)])
    env = make_env(cfg.env)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # explicit bf16 on a host without it
        agent = ddpg_her.Agent(cfg, env)
    env.close()
    assert agent.cai.autocast_dtype == train
    assert agent.cai.scorer.autocast_dtype == score
    assert agent.policy.scorer.autocast_dtype == score


@pytest.mark.parametrize("variant, release", [("all", 2), ("act", 2), ("intrinsic", 4)])
def test_model_schedule_default_and_release(variant, release, tmp_path):
    """Without --cai-multiplier every variant takes x0.25 (the schedule of the 8-seed evidence);
    --cai-multiplier -1 takes the authors' released config of the variant: x2 for CAI-all and
    CAI-act (pickandplace_cai_all.gin and pickandplace_cai_active.gin set none), x4 for
    intrinsic; an explicit multiplier wins."""
    small = [a for a in SMALL if a not in ("--cai-multiplier", "0.1")]
    env = make_env("FetchPush")
    for flags, multiplier in (
        ([], 0.25),
        (["--cai-multiplier", "-1"], release),
        (["--cai-multiplier", "0.5"], 0.5),
    ):
        cfg = ddpg_her.parse_config(
            [*small, "--variant", variant, *flags, "--logdir", str(tmp_path)]
        )
        agent = ddpg_her.Agent(cfg, env)
        assert agent.cai.schedule.multiplier == multiplier
        assert agent.cai.schedule.multiplier_initial == 0.25
    env.close()


def test_bad_precision_is_refused():
    for flag in ("--cai-precision", "--cai-score-precision"):
        with pytest.raises(SystemExit):
            ddpg_her.parse_config([flag, "fp16"])


def test_results_collector_counts_a_float32_rate_as_reaching_its_level():
    """45 of 50 successes is stored as 0.8999999761581421: it reaches 0.9 (it was missed)."""
    rate = float(torch.tensor(45 / 50, dtype=torch.float32))
    assert rate < 0.9
    rows = [{"episodes": 100, "success_rate": 0.88}, {"episodes": 200, "success_rate": rate}]
    assert first_reaching(rows, 0.9) == 200
    assert first_reaching(rows, 0.95) is None


def _agent(tmp_path, *flags):
    cfg = ddpg_her.parse_config([*SMALL, *flags, "--logdir", str(tmp_path)])
    torch.manual_seed(cfg.seed)
    env = make_env(cfg.env)
    env.set_seed(0)
    agent = ddpg_her.Agent(cfg, env)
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


def test_partial_rescoring_reaches_the_trainer(tmp_path):
    flags = ("--variant", "all", "--cai-rescore-latest-episodes", "3")
    _, agent, _ = _agent(tmp_path, *flags, "--cai-full-rescore-every", "2")
    assert (agent.cai.rescore_latest_episodes, agent.cai.full_rescore_every) == (3, 2)
    _, default, _ = _agent(tmp_path, "--variant", "all")
    assert (default.cai.rescore_latest_episodes, default.cai.full_rescore_every) == (None, 1)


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


def test_non_finite_losses_change_no_weights_or_priorities(tmp_path):
    for mode in ("fused", "separate"):
        _, agent, episode = _agent(tmp_path, "--variant", "per", "--optimizers", mode)
        agent.store(episode.unsqueeze(0))
        with torch.no_grad():  # a diverged critic
            params = agent.loss.value_network_params.flatten_keys()
            params[next(k for k in params.keys() if k.endswith("weight"))].fill_(float("inf"))
        weights = [p.detach().clone() for p in agent.loss.parameters()]
        priorities = [agent.rb.sampler._sum_tree[i] for i in range(50)]
        with pytest.raises(ddpg_her.NonFiniteError, match="critic loss is not finite"):
            agent.update(2)
        assert all(_same(a, b.detach()) for a, b in zip(weights, agent.loss.parameters()))
        assert all(not o.state for o in agent.optimizers)  # no Adam step was taken
        assert [agent.rb.sampler._sum_tree[i] for i in range(50)] == priorities


def _same(a, b):
    return torch.equal(a, b) or bool(((a == b) | (a.isnan() & b.isnan())).all())


def test_legacy_defaults_keep_old_runs_resuming_as_they_ran(tmp_path):
    """An option that a saved run predates resumes only with the value such runs had."""
    import dataclasses
    import json
    import typing

    from torchrl_oc.utils.run_dir import prepare_logdir

    fields = {f.name: f for f in dataclasses.fields(ddpg_her.Config)}
    hints = typing.get_type_hints(ddpg_her.Config)
    for name, value in ddpg_her.LEGACY_DEFAULTS.items():
        assert name in fields, name
        choices = typing.get_args(hints[name])
        if choices:  # a Literal: the legacy value is one of its choices
            assert value in choices, (name, value)
        else:
            hints[name](value)  # parses as the field's type
    logdir = tmp_path / "old_run"
    cfg = ddpg_her.parse_config(["--variant", "all", "--logdir", str(logdir)])
    prepare_logdir(cfg, logdir, False, ddpg_her.RESUMABLE, ddpg_her.LEGACY_DEFAULTS)
    saved = json.loads((logdir / "config.json").read_text())
    for name in ("bonus_timing", "target_update"):  # a run from before these options
        saved.pop(name)
    (logdir / "config.json").write_text(json.dumps(saved))
    (logdir / "checkpoint").mkdir()
    (logdir / "checkpoint" / "state.pt").touch()
    resumed = dataclasses.replace(cfg, resume=True)
    with pytest.raises(SystemExit, match="target_update.*before the option existed"):
        prepare_logdir(resumed, logdir, True, ddpg_her.RESUMABLE, ddpg_her.LEGACY_DEFAULTS)
    assert json.loads((logdir / "config.json").read_text()) == saved  # nothing written
    legacy = dataclasses.replace(resumed, target_update="episode", bonus_timing="next")
    prepare_logdir(legacy, logdir, True, ddpg_her.RESUMABLE, ddpg_her.LEGACY_DEFAULTS)
