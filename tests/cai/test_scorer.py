"""Tests for torchrl_oc.cai.scorer.CAIScorer."""

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import Bounded, Categorical, LazyTensorStorage, ReplayBuffer, Unbounded
from torchrl.envs import SerialEnv
from torchrl.testing.mocking_classes import ContinuousActionVecMockEnv

from torchrl_oc.cai.kl import gaussian_entropy, kl_to_mixture
from torchrl_oc.cai.scorer import CAIScorer
from torchrl_oc.modules.transition_model import GaussianTransitionModel
from torchrl_oc.objectives.transition import TransitionModelLoss

OBS, ACT, TGT = 6, 2, 3
SPEC = Bounded(-1.0, 1.0, shape=(ACT,))


@pytest.fixture
def one_thread():
    """Tiny models train faster on one intra-op thread (and do not stall on a busy shared CPU)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _model(seed=0, **kw):
    torch.manual_seed(seed)
    kw = {"num_cells": 16, "depth": 2, **kw}
    return GaussianTransitionModel(OBS, ACT, TGT, **kw).eval()


def _obs(*batch, seed=0):
    return torch.randn(*batch, OBS, generator=torch.Generator().manual_seed(seed))


def _linear_model(action_gain):
    """depth-0 model: loc = W [s, a] + b with the action columns scaled, scale independent of a."""
    model = GaussianTransitionModel(OBS, ACT, TGT, depth=0, input_norm=None).eval()
    with torch.no_grad():
        w = model.mlp[0].weight  # [2 * TGT, OBS + ACT]
        w[:TGT, OBS:] = action_gain * torch.tensor([[1.0, 0.5], [-0.3, 1.0], [0.2, 0.2]])
        w[TGT:, OBS:] = 0.0
    return model


@pytest.mark.parametrize("batch", [(), (7,), (2, 3, 4)])
def test_outputs_any_batch_shape(batch):
    scorer = CAIScorer(
        _model(), SPEC, num_samples=8, seed=0, entropy_key="cai_entropy", write_candidates=True
    )
    td = TensorDict({"observation": _obs(*batch)}, batch)
    scorer(td)
    assert td["cai_score"].shape == (*batch, 1) and td["cai_score"].dtype == torch.float32
    assert td["cai_entropy"].shape == (*batch, 1)
    assert td["cai_candidates"].shape == (*batch, 8, ACT)
    assert td["cai_candidate_scores"].shape == (*batch, 8)
    assert set(scorer.out_keys) == {
        "cai_score",
        "cai_entropy",
        "cai_candidates",
        "cai_candidate_scores",
    }


def test_score_equals_manual_estimator():
    model = _model()
    scorer = CAIScorer(model, SPEC, num_samples=16, seed=1, entropy_key="h", write_candidates=True)
    td = scorer(TensorDict({"observation": _obs(10)}, [10]))
    cand = td["cai_candidates"]
    with torch.no_grad():
        loc, scale = model.loc_scale(td["observation"].unsqueeze(-2).expand(10, 16, OBS), cand)
    kl = kl_to_mixture(loc, scale)
    torch.testing.assert_close(td["cai_candidate_scores"], kl, atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(td["cai_score"], kl.mean(-1, keepdim=True), atol=1e-5, rtol=1e-4)
    expected_h = kl.mean(-1) + gaussian_entropy(scale).mean(-1)
    torch.testing.assert_close(td["h"], expected_h.unsqueeze(-1), atol=1e-5, rtol=1e-4)


def test_candidates_uniform_in_box():
    spec = Bounded(torch.tensor([-1.0, 0.0]), torch.tensor([1.0, 3.0]), shape=(2,))
    scorer = CAIScorer(_model(), spec, num_samples=64, seed=0, write_candidates=True)
    cand = scorer(TensorDict({"observation": _obs(200)}, [200]))["cai_candidates"]
    low, high = cand.flatten(0, 1).min(0).values, cand.flatten(0, 1).max(0).values
    assert (low >= spec.space.low).all() and (high <= spec.space.high).all()
    torch.testing.assert_close(low, spec.space.low, atol=0.01, rtol=0)
    torch.testing.assert_close(high, spec.space.high, atol=0.01, rtol=0)
    torch.testing.assert_close(cand.mean((0, 1)), torch.tensor([0.0, 1.5]), atol=0.03, rtol=0)


def test_zero_for_model_ignoring_action():
    model = _model()
    with torch.no_grad():
        model.mlp[0].weight[:, OBS:] = 0.0  # the action cannot reach the output
    scorer = CAIScorer(model, SPEC, num_samples=32, seed=0, write_candidates=True)
    td = scorer(TensorDict({"observation": _obs(50) * 3}, [50]))
    assert td["cai_score"].abs().max() < 1e-5
    assert td["cai_candidate_scores"].abs().max() < 1e-5


def test_score_grows_with_action_effect():
    obs = TensorDict({"observation": _obs(40)}, [40])
    means = []
    for gain in (0.0, 0.01, 0.1, 0.5, 2.0):
        td = CAIScorer(_linear_model(gain), SPEC, num_samples=32, seed=0)(obs.clone())
        means.append(td["cai_score"].mean().item())
    assert means[0] == pytest.approx(0.0, abs=1e-6)
    assert all(b > a for a, b in zip(means, means[1:])), means
    assert means[-1] > 1.0


def test_batch_layout_and_chunk_size_invariance():
    model = _model()
    obs = _obs(60)
    ref = CAIScorer(model, SPEC, num_samples=16, seed=3, chunk_size=1000, write_candidates=True)(
        TensorDict({"observation": obs}, [60])
    )
    for chunk in (1, 7, 60):
        for batch in ((60,), (6, 10), (3, 4, 5)):
            scorer = CAIScorer(
                model,
                SPEC,
                num_samples=16,
                seed=3,
                chunk_size=chunk,
                write_candidates=True,
                kl_chunk_size=5,
            )
            td = scorer(TensorDict({"observation": obs.reshape(*batch, OBS)}, batch))
            assert torch.equal(td["cai_candidates"].reshape(60, 16, ACT), ref["cai_candidates"])
            torch.testing.assert_close(
                td["cai_score"].reshape(60, 1), ref["cai_score"], atol=1e-5, rtol=1e-5
            )


def test_seed_and_generator():
    model, td = _model(), TensorDict({"observation": _obs(5)}, [5])

    def cand(**kw):
        s = CAIScorer(model, SPEC, num_samples=4, write_candidates=True, **kw)
        return s(td.clone())["cai_candidates"]

    assert torch.equal(cand(seed=0), cand(seed=0))
    assert not torch.equal(cand(seed=0), cand(seed=1))
    assert torch.equal(cand(seed=5), cand(generator=torch.Generator().manual_seed(5)))
    assert cand().shape == (5, 4, ACT)  # global RNG


def test_dict_of_models_matches_single_scorers():
    models = {"block": _model(0), "gripper": _model(1)}
    obs = TensorDict({"observation": _obs(2, 9)}, [2, 9])
    multi = CAIScorer(models, SPEC, num_samples=8, seed=0, entropy_key="h", write_candidates=True)
    td = multi(obs.clone())
    for name, model in models.items():
        single = CAIScorer(
            model, SPEC, num_samples=8, seed=0, entropy_key="h", write_candidates=True
        )(obs.clone())
        torch.testing.assert_close(td["cai", name], single["cai_score"])
        torch.testing.assert_close(td["h", name], single["h"])
        torch.testing.assert_close(td["cai_candidate_scores", name], single["cai_candidate_scores"])
        assert torch.equal(td["cai_candidates"], single["cai_candidates"])
    assert ("cai", "block") in multi.out_keys and "cai_candidates" in multi.out_keys
    assert not torch.allclose(td["cai", "block"], td["cai", "gripper"])


def test_generic_tensordict_module():
    gain = torch.tensor([[1.0, 0.0, 0.5], [0.0, 1.0, 0.5]])

    class Linear(nn.Module):
        def forward(self, obs, act):
            return obs[..., :TGT] + act @ gain, torch.full_like(obs[..., :TGT], 0.1)

    model = TensorDictModule(Linear(), in_keys=["observation", "action"], out_keys=["mu", "sd"])
    td = CAIScorer(model, SPEC, num_samples=16, seed=0)(TensorDict({"observation": _obs(8)}, [8]))
    assert td["cai_score"].shape == (8, 1) and (td["cai_score"] > 1.0).all()


def test_model_mode_and_stats_restored():
    model = _model().train()
    running_mean = model.norm.running_mean.clone()
    scorer = CAIScorer(model, SPEC, num_samples=8, seed=0)
    scorer(TensorDict({"observation": _obs(20) + 5.0}, [20]))
    assert model.training
    assert torch.equal(model.norm.running_mean, running_mean)


def test_outputs_are_regular_tensors():
    td = CAIScorer(_model(), SPEC, num_samples=4, seed=0)(TensorDict({"observation": _obs(3)}, [3]))
    assert not td["cai_score"].is_inference()
    td["cai_score"].clamp_(0.0, 1.0)  # in-place use outside inference mode works


def test_bfloat16_autocast_close_to_fp32():
    model = _model(num_cells=64)
    obs = TensorDict({"observation": _obs(64)}, [64])
    fp32 = CAIScorer(model, SPEC, num_samples=16, seed=0)(obs.clone())["cai_score"]
    bf16 = CAIScorer(model, SPEC, num_samples=16, seed=0, autocast_dtype=torch.bfloat16)(
        obs.clone()
    )["cai_score"]
    assert bf16.dtype == torch.float32
    assert (bf16 - fp32).abs().max() < 0.01 + 0.05 * fp32.abs().max()


def test_empty_batch():
    td = CAIScorer(_model(), SPEC, num_samples=4, write_candidates=True)(
        TensorDict({"observation": torch.zeros(0, OBS)}, [0])
    )
    assert td["cai_score"].shape == (0, 1) and td["cai_candidates"].shape == (0, 4, ACT)


def test_learned_model_scores_controllable_states_higher(one_thread):
    """Train on data where the action moves the object only when obs[0] > 0."""
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    model = GaussianTransitionModel(OBS, ACT, TGT, num_cells=32, depth=2, activation_class=nn.ReLU)
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    a_mat = torch.tensor([[1.0, 0.0, 0.5], [0.0, 1.0, -0.5]])
    for _ in range(150):
        obs = torch.randn(128, OBS, generator=g)
        act = torch.rand(128, ACT, generator=g) * 2 - 1
        target = (obs[:, :1] > 0) * act @ a_mat + 0.05 * torch.randn(128, TGT, generator=g)
        loc, scale = model.loc_scale(obs, act)
        nll = nn.functional.gaussian_nll_loss(loc, target, scale.square(), full=True)
        opt.zero_grad()
        nll.backward()
        opt.step()
    obs = torch.randn(400, OBS, generator=g)
    score = CAIScorer(model, SPEC, num_samples=32, seed=0).score(obs)["cai_score"].squeeze(-1)
    control = obs[:, 0] > 0.3
    no_control = obs[:, 0] < -0.3
    assert score[control].mean() > 1.0
    assert score[no_control].mean() < 0.3 * score[control].mean()


def test_bad_input_raises_and_writes_nothing():
    scorer = CAIScorer(_model(), SPEC, num_samples=4, seed=0, write_candidates=True)
    td = TensorDict({"observation": torch.randn(5, OBS + 1)}, [5])
    with pytest.raises(ValueError, match="expects 6"):
        scorer(td)
    assert set(td.keys()) == {"observation"}
    obs = _obs(5)
    obs[2, 1] = float("nan")
    td = TensorDict({"observation": obs}, [5])
    with pytest.raises(ValueError, match="NaN"):
        scorer(td)
    assert set(td.keys()) == {"observation"}


def test_bad_construction():
    with pytest.raises(ValueError, match="Bounded"):
        CAIScorer(_model(), Categorical(4))
    with pytest.raises(ValueError, match="Bounded"):
        CAIScorer(_model(), Unbounded(shape=(ACT,)))
    with pytest.raises(ValueError, match="action spec has size 3"):
        CAIScorer(_model(), Bounded(-1.0, 1.0, shape=(3,)))
    with pytest.raises(ValueError, match="num_samples"):
        CAIScorer(_model(), SPEC, num_samples=0)
    with pytest.raises(ValueError, match="chunk_size"):
        CAIScorer(_model(), SPEC, chunk_size=0)
    with pytest.raises(ValueError, match="either generator or seed"):
        CAIScorer(_model(), SPEC, seed=0, generator=torch.Generator())
    with pytest.raises(ValueError, match="empty"):
        CAIScorer({}, SPEC)
    with pytest.raises(ValueError, match="kl_method"):
        CAIScorer(_model(), SPEC, kl_method="mc")


def test_batched_action_spec():
    spec = Bounded(-2.0, 2.0, shape=(4, ACT))  # e.g. the spec of a batch of 4 envs
    scorer = CAIScorer(_model(), spec, num_samples=4, write_candidates=True, seed=0)
    cand = scorer(TensorDict({"observation": _obs(4)}, [4]))["cai_candidates"]
    assert cand.shape == (4, 4, ACT) and cand.abs().max() <= 2.0


def test_on_batched_env_rollout_replay_buffer_and_loss():
    """Score a [n_envs, T] rollout of a batched TorchRL env, next states too, then replay it."""
    env = SerialEnv(2, ContinuousActionVecMockEnv)
    env.set_seed(0)
    rollout = env.rollout(6)  # [2, 6]
    model = GaussianTransitionModel(7, 7, 7, num_cells=16, depth=1)
    loss_fn = TransitionModelLoss(model)
    loss_fn.set_keys(target="observation", next_target=("next", "observation"))
    assert torch.isfinite(loss_fn(rollout)["loss_transition"])
    scorer = CAIScorer(model, env.action_spec, num_samples=8, seed=0)  # spec shape [2, 7]
    scorer(rollout)
    CAIScorer(
        model,
        env.action_spec,
        num_samples=8,
        seed=0,
        observation_key=("next", "observation"),
        out_key=("next", "cai_score"),
    )(rollout)
    env.close()
    assert rollout["cai_score"].shape == rollout["next", "cai_score"].shape == (2, 6, 1)
    assert not torch.equal(rollout["next", "cai_score"], rollout["cai_score"])
    rb = ReplayBuffer(storage=LazyTensorStorage(100), batch_size=4)
    rb.extend(rollout.reshape(-1))
    sample = rb.sample()
    assert sample["cai_score"].shape == (4, 1) and sample["next", "cai_score"].shape == (4, 1)
