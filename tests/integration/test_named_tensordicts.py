"""Every public transform, module and loss on the three tensordicts users hand them.

* a named rollout: ``env.rollout(T)`` names its time dimension (``names=["time"]``);
* a collector batch: ``torchrl.collectors.Collector`` output, ``[T]`` (also named ``"time"``);
* a replay-buffer sample: ``[B]``, unnamed.

Components that write sub-tensordicts with extra batch dimensions (slots ``[*B, K]``, goals)
failed on the first two before ``torchrl_oc.utils.tensordict.set_child``.
"""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs import Compose, TransformedEnv
from torchrl.objectives import SACLoss

from torchrl_oc.cai import CAIRewardBonus, CAIScorer, CausalActionExploration
from torchrl_oc.envs import make_env
from torchrl_oc.modules import (
    GaussianTransitionModel,
    GoalConditionedMLP,
    RunningNormalizer,
    SlotAutoencoder,
    make_slot_goal_sac_actor,
    save_slot_model,
)
from torchrl_oc.modules.goal_attention import SlotGoalCritic
from torchrl_oc.objectives import GoalDDPGLoss, TransitionModelLoss
from torchrl_oc.smorl import GoalSpaceDensity, MatchingReward, make_smorl_env
from torchrl_oc.transforms import GroundTruthSlots, SlotEncoderTransform, SlotPermanence

KINDS = ("rollout", "collector", "sample")
T = 6


@pytest.fixture(autouse=True)
def _one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _three_kinds(env_fn, policy=None, seed=0):
    """{kind: tensordict} from one env: a rollout, a collector batch, a replay-buffer sample."""
    env = env_fn()
    env.set_seed(seed)
    rollout = env.rollout(T, policy)
    collector = Collector(env_fn, policy, frames_per_batch=T, total_frames=T)
    collector.set_seed(seed)
    batch = next(iter(collector))
    collector.shutdown()
    rb = ReplayBuffer(storage=LazyTensorStorage(100), batch_size=4)
    rb.extend(rollout.clone().exclude("_weight", "index"))
    sample = rb.sample()
    env.close()
    assert rollout.names[0] == "time"  # the case this file exists for
    return {"rollout": rollout, "collector": batch, "sample": sample}


# -- slots -------------------------------------------------------------------------------------
def _gt_env():
    return TransformedEnv(make_env("MultiObjectRearrange", n_objects=2), GroundTruthSlots())


@pytest.fixture(scope="module")
def gt_data():
    return _three_kinds(_gt_env)


@pytest.fixture(scope="module")
def raw_rearrange():
    env = make_env("MultiObjectRearrange", n_objects=2)
    env.set_seed(0)
    rollout = env.rollout(T)
    env.close()
    return rollout


def test_ground_truth_slots_on_a_named_rollout(raw_rearrange):
    out = GroundTruthSlots()(raw_rearrange.clone())
    assert out["slots"].batch_size == (T, 3) and out["slots"].names == ["time", None]


@pytest.mark.parametrize("kind", KINDS)
def test_ground_truth_slots_in_an_env(gt_data, kind):
    td = gt_data[kind]
    assert td["next", "slots", "where"].shape == (*td.batch_size, 3, 2)
    # applied again outside the env, on the same data: the same slots
    again = GroundTruthSlots()(td.exclude("slots"))
    torch.testing.assert_close(again["slots", "where"], td["slots", "where"])


@pytest.fixture(scope="module")
def encoder(tmp_path_factory):
    torch.manual_seed(0)
    model = SlotAutoencoder.build(32, 4, slot_dim=8, hidden=8, broadcast_size=8)
    return save_slot_model(tmp_path_factory.mktemp("enc") / "slots.pt", model)


def _pixel_env(path):
    env = make_env("MultiObjectRearrange", n_objects=2, from_pixels=True, image_size=32)
    return TransformedEnv(
        env,
        Compose(
            SlotEncoderTransform.from_checkpoint(path, recurrent=True), SlotPermanence(max_age=3)
        ),
    )


@pytest.fixture(scope="module")
def pixel_data(encoder):
    import functools

    return _three_kinds(functools.partial(_pixel_env, encoder))


@pytest.mark.parametrize("kind", KINDS)
def test_slot_encoder_transform(pixel_data, encoder, kind):
    td = pixel_data[kind]
    assert td["next", "slots", "where"].shape == (*td.batch_size, 4, 4)
    transform = SlotEncoderTransform.from_checkpoint(encoder)
    out = transform(td.exclude("slots", ("next", "slots")).clone())
    assert out["slots", "mask"].shape == (*td.batch_size, 4, 32, 32)


@pytest.mark.parametrize("kind", KINDS)
def test_slot_permanence_and_matching_reward(pixel_data, kind):
    td = pixel_data[kind].clone()
    held = SlotPermanence(max_age=3)
    assert td["next", "slots", held.age_key].shape == (*td.batch_size, 4)  # inside the env
    out = held._step(td, td["next"].clone())  # one step, over the whole batch at once
    assert out["slots", held.age_key].shape == (*td.batch_size, 4)
    goal = TensorDict(
        {"what": torch.rand(*td.batch_size, 3), "where": torch.rand(*td.batch_size, 4)},
        td.batch_size,
    )
    td.set("goal", goal)
    out = MatchingReward()(td)
    assert out["next", "reward"].shape[: td.batch_dims] == td.batch_size


# -- SMORL training env: imagined goals, eq. 7 reward, the attention policy and SAC ----------
def _smorl_env():
    where = torch.rand(200, 3, 2) * torch.tensor([0.3, 0.5]) + torch.tensor([1.15, 0.5])
    density = GoalSpaceDensity(2, max_points=200).fit(
        where, torch.ones(200, 3, dtype=torch.bool), generator=torch.Generator().manual_seed(0)
    )
    return make_smorl_env(
        2, max_episode_steps=4, density=density, reward=MatchingReward(), generator=None
    )


@pytest.fixture(scope="module")
def smorl_data():
    return _three_kinds(_smorl_env)


@pytest.mark.parametrize("kind", KINDS)
def test_smorl_policy_and_sac_loss(smorl_data, kind):
    td = smorl_data[kind].clone()
    spec = _smorl_env().action_spec
    slot_dim = td["slots", "what"].shape[-1] + td["slots", "where"].shape[-1]
    actor = make_slot_goal_sac_actor(slot_dim, spec)
    out = actor(td.clone())
    assert out["action"].shape == (*td.batch_size, 2)
    critic = SlotGoalCritic(slot_dim, action_dim=2)
    loss = SACLoss(actor, critic, num_qvalue_nets=2)
    losses = loss(td.exclude("sample_log_prob", "action_log_prob"))
    assert torch.isfinite(losses["loss_qvalue"]) and torch.isfinite(losses["loss_actor"])


# -- CAI on Fetch: scorer, exploration, bonus, transition and DDPG losses ---------------------
def _fetch_env():
    return make_env("FetchPickAndPlace")


@pytest.fixture(scope="module")
def fetch_data():
    return _three_kinds(_fetch_env)


def _model():
    torch.manual_seed(0)
    return GaussianTransitionModel(25, 4, 3, num_cells=16, depth=2)


@pytest.mark.parametrize("kind", KINDS)
def test_cai_scorer_bonus_and_transition_loss(fetch_data, kind):
    td = fetch_data[kind].clone()
    model = _model()
    loss = TransitionModelLoss(model, target_scale=50.0)
    assert torch.isfinite(loss(td)["loss_transition"])
    model.eval()
    spec = _fetch_env().action_spec
    scored = CAIScorer(model, spec, num_samples=4, seed=0)(td)
    assert scored["cai_score"].shape[: td.batch_dims] == td.batch_size
    td.set(("next", "cai_score"), scored["cai_score"].clone())
    out = CAIRewardBonus(0.2, c_max=2.0)(td.clone())
    assert out["next", "reward"].shape[: td.batch_dims] == td.batch_size


@pytest.mark.parametrize("kind", KINDS)
def test_cai_exploration_and_ddpg_loss(fetch_data, kind):
    from tensordict.nn import TensorDictModule
    from torchrl.modules import ValueOperator

    td = fetch_data[kind].clone()
    spec = _fetch_env().action_spec
    obs_norm, goal_norm = RunningNormalizer(25), RunningNormalizer(3)
    actor = TensorDictModule(
        GoalConditionedMLP(obs_norm, goal_norm, 4, tanh_output=True),
        in_keys=["observation", "desired_goal"],
        out_keys=["action"],
    )
    critic = ValueOperator(
        GoalConditionedMLP(obs_norm, goal_norm, 1, action_dim=4),
        in_keys=["observation", "desired_goal", "action"],
    )
    model = _model().eval()
    policy = CausalActionExploration(
        actor, spec, scorer=CAIScorer(model, spec, num_samples=4, write_candidates=True), eps=0.3
    )
    out = policy(td.exclude("action").clone())
    assert out["action"].shape == (*td.batch_size, 4)
    loss = GoalDDPGLoss(actor, critic, delay_actor=True, delay_value=True)
    loss.make_value_estimator(gamma=0.98)
    losses = loss(td)
    assert torch.isfinite(losses["loss_actor"]) and torch.isfinite(losses["loss_value"])
