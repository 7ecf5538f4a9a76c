"""Tests for torchrl_oc.cai.exploration.CausalActionExploration."""

import math

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.data import Bounded, Composite
from torchrl.envs import SerialEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.testing.mocking_classes import ContinuousActionVecMockEnv

from torchrl_oc.cai.exploration import CausalActionExploration
from torchrl_oc.cai.scorer import CAIScorer
from torchrl_oc.modules.transition_model import GaussianTransitionModel

OBS, ACT = 7, 2
LOW, HIGH = torch.tensor([-1.0, 0.0]), torch.tensor([1.0, 4.0])
SPEC = Bounded(LOW, HIGH, shape=(ACT,))


@pytest.fixture(autouse=True)
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _const_policy(value, obs_dim=OBS):
    """A linear actor with zero weights: outputs ``value`` whatever the observation."""
    net = nn.Linear(obs_dim, len(value))
    with torch.no_grad():
        net.weight.zero_()
        net.bias.copy_(torch.as_tensor(value))
    return TensorDictModule(net, in_keys=["observation"], out_keys=["action"])


def _actor(seed=0, obs_dim=OBS, act_dim=ACT):
    torch.manual_seed(seed)
    return TensorDictModule(
        nn.Sequential(nn.Linear(obs_dim, act_dim), nn.Tanh()),
        in_keys=["observation"],
        out_keys=["action"],
    )


def _scorer(seed=0, spec=SPEC, obs_dim=OBS, num_samples=16):
    torch.manual_seed(seed)
    model = GaussianTransitionModel(obs_dim, spec.shape[-1], 3, num_cells=16, depth=2).eval()
    return CAIScorer(model, spec, num_samples=num_samples, write_candidates=True, seed=seed)


def _obs(*batch, seed=0):
    return torch.randn(*batch, OBS, generator=torch.Generator().manual_seed(seed))


def _gen(seed=0):
    return torch.Generator().manual_seed(seed)


def _within(p_hat, p, n, sigmas=5.0):
    return abs(p_hat - p) <= sigmas * math.sqrt(p * (1 - p) / n) + 1e-12


def test_exploration_fractions():
    n = 20_000
    policy = CausalActionExploration(
        _actor(),
        SPEC,
        scorer=_scorer(num_samples=8),
        eps=0.3,
        fraction_active=0.4,
        explored_key="explored",
        active_key="active",
        generator=_gen(1),
    )
    td = policy(TensorDict({"observation": _obs(n)}, [n]))
    explored, active = td["explored"], td["active"]
    assert _within(explored.float().mean().item(), 0.3, n)
    assert not (active & ~explored).any()
    n_exp = int(explored.sum())
    assert _within(active[explored].float().mean().item(), 0.4, n_exp)
    assert ((td["action"] >= LOW) & (td["action"] <= HIGH)).all()


def test_uniform_actions_cover_the_box():
    n = 20_000
    policy = CausalActionExploration(
        _const_policy([0.9, 3.9]), SPEC, eps=1.0, fraction_active=0.0, generator=_gen(2)
    )
    a = policy(TensorDict({"observation": _obs(n)}, [n]))["action"]
    assert ((a >= LOW) & (a <= HIGH)).all()
    width = HIGH - LOW
    torch.testing.assert_close(a.min(0).values, LOW, atol=0.01 * width.max().item(), rtol=0)
    torch.testing.assert_close(a.max(0).values, HIGH, atol=0.01 * width.max().item(), rtol=0)
    torch.testing.assert_close(a.mean(0), (LOW + HIGH) / 2, atol=0.03, rtol=0)
    torch.testing.assert_close(a.std(0), width / math.sqrt(12), rtol=0.03, atol=0)
    # each quarter of each dimension gets a quarter of the actions
    quarters = ((a - LOW) / width * 4).long().clamp(max=3)
    for d in range(ACT):
        counts = torch.bincount(quarters[:, d], minlength=4).float() / n
        assert all(_within(c.item(), 0.25, n) for c in counts), counts


def test_gaussian_noise_std_and_mean():
    n = 20_000
    centre = (LOW + HIGH) / 2
    policy = CausalActionExploration(
        _const_policy(centre.tolist()),
        SPEC,
        eps=0.0,
        fraction_active=0.0,
        noise_std=0.2,
        explored_key="explored",
        generator=_gen(3),
    )
    td = policy(TensorDict({"observation": _obs(n)}, [n]))
    assert not td["explored"].any()
    noise = td["action"] - centre
    expected_std = 0.2 * (HIGH - LOW) / 2  # [0.2, 0.4]
    torch.testing.assert_close(noise.std(0), expected_std, rtol=0.03, atol=0)
    torch.testing.assert_close(noise.mean(0), torch.zeros(ACT), atol=0.01, rtol=0)


def test_noisy_actions_clipped_to_box():
    n = 5_000
    # the policy proposes actions far outside the box; noise must not push them out either
    policy = CausalActionExploration(
        _const_policy([5.0, -3.0]), SPEC, eps=0.0, fraction_active=0.0, generator=_gen(4)
    )
    a = policy(TensorDict({"observation": _obs(n)}, [n]))["action"]
    assert torch.equal(a, torch.stack([HIGH[0].expand(n), LOW[1].expand(n)], -1))
    near_edge = CausalActionExploration(
        _const_policy([0.95, 0.1]), SPEC, eps=0.3, noise_std=0.5, fraction_active=0.0
    )
    a = near_edge(TensorDict({"observation": _obs(n)}, [n]))["action"]
    assert ((a >= LOW) & (a <= HIGH)).all()
    assert (a[:, 0] == HIGH[0]).any() and (a[:, 1] == LOW[1]).any()  # clipping happened


@pytest.mark.parametrize(
    "mode",
    [ExplorationType.DETERMINISTIC, ExplorationType.MODE, ExplorationType.MEAN],
)
def test_non_random_modes_give_the_bare_policy(mode):
    actor = _const_policy([5.0, 2.0])  # outside the box: not even clipped
    policy = CausalActionExploration(
        actor, SPEC, scorer=_scorer(), eps=1.0, explored_key="explored", generator=_gen(0)
    )
    td = TensorDict({"observation": _obs(3, 4)}, [3, 4])
    with set_exploration_type(mode):
        out = policy(td.clone())
    assert torch.equal(out["action"], actor(td.clone())["action"])
    assert out["explored"].shape == (3, 4) and not out["explored"].any()
    with set_exploration_type(ExplorationType.RANDOM):
        assert not torch.equal(policy(td.clone())["action"], out["action"])


def test_argmax_is_the_best_candidate():
    """All rows active: the action is the candidate of highest candidate score (twin scorer)."""
    n = 64
    obs = _obs(n, seed=5)
    policy = CausalActionExploration(
        _actor(), SPEC, scorer=_scorer(seed=7), eps=1.0, fraction_active=1.0, generator=_gen(0)
    )
    a = policy(TensorDict({"observation": obs}, [n]))["action"]
    twin = _scorer(seed=7)  # same weights and candidate RNG: the same candidates
    res = twin.score(obs)
    cand, scores = res["cai_candidates"], res["cai_candidate_scores"]
    best = cand[torch.arange(n), scores.argmax(-1)]
    torch.testing.assert_close(a, best, rtol=0, atol=0)
    # the chosen candidate's score is the maximum, and it beats a random candidate on average
    chosen = scores.max(-1).values
    assert (chosen >= scores[:, 0]).all() and (chosen > scores.mean(-1)).all()


def test_scorer_called_on_active_rows_only():
    n = 400
    obs = _obs(n, seed=6)
    policy = CausalActionExploration(
        _actor(),
        SPEC,
        scorer=_scorer(seed=3),
        eps=0.5,
        fraction_active=0.5,
        active_key="active",
        explored_key="explored",
        generator=_gen(8),
    )
    td = policy(TensorDict({"observation": obs}, [n]))
    active = td["active"]
    assert 0 < active.sum() < n
    res = _scorer(seed=3).score(obs[active])  # a twin sees only the active rows
    best = res["cai_candidates"][
        torch.arange(int(active.sum())), res["cai_candidate_scores"].argmax(-1)
    ]
    torch.testing.assert_close(td["action"][active], best, rtol=0, atol=0)
    # exploratory but not active rows are uniform draws, not the policy's action
    uniform_rows = td["explored"] & ~active
    policy_action = _actor()(TensorDict({"observation": obs}, [n]))["action"]
    assert not torch.isclose(td["action"][uniform_rows], policy_action[uniform_rows]).all(-1).any()


def test_several_entities_sum_candidate_scores():
    torch.manual_seed(0)
    models = {
        name: GaussianTransitionModel(OBS, ACT, 3, num_cells=16, depth=2).eval()
        for name in ("a", "b")
    }
    obs = _obs(32, seed=9)

    def make():
        return CAIScorer(models, SPEC, num_samples=8, write_candidates=True, seed=4)

    policy = CausalActionExploration(_actor(), SPEC, scorer=make(), eps=1.0, generator=_gen(0))
    a = policy(TensorDict({"observation": obs}, [32]))["action"]
    res = make().score(obs)
    total = res[("cai_candidate_scores", "a")] + res[("cai_candidate_scores", "b")]
    torch.testing.assert_close(a, res["cai_candidates"][torch.arange(32), total.argmax(-1)])


@pytest.mark.parametrize("batch", [(), (4,), (2, 3)])
def test_batch_shapes(batch):
    policy = CausalActionExploration(
        _actor(),
        SPEC,
        scorer=_scorer(),
        eps=0.5,
        fraction_active=0.5,
        explored_key="explored",
        active_key=("flags", "active"),
        generator=_gen(0),
    )
    td = policy(TensorDict({"observation": _obs(*batch)}, batch))
    assert td["action"].shape == (*batch, ACT)
    assert td["explored"].shape == batch and td["flags", "active"].shape == batch
    assert ((td["action"] >= LOW) & (td["action"] <= HIGH)).all()


def test_after_policy_in_sequential_and_composite_spec():
    actor = _actor()
    spec = Composite(action=SPEC)
    explore = CausalActionExploration(None, spec, eps=0.0, fraction_active=0.0, generator=_gen(0))
    seq = TensorDictSequential(actor, explore)
    td = seq(TensorDict({"observation": _obs(10)}, [10]))
    base = actor(TensorDict({"observation": _obs(10)}, [10]))["action"]
    assert not torch.equal(td["action"], base)
    assert (td["action"] - base).abs().max() < 2.0  # noise around the policy action


def test_same_generator_seed_same_actions():
    obs = TensorDict({"observation": _obs(50)}, [50])

    def make():
        return CausalActionExploration(
            _actor(), SPEC, scorer=_scorer(seed=1), eps=0.5, generator=_gen(11)
        )

    assert torch.equal(make()(obs.clone())["action"], make()(obs.clone())["action"])


def test_rollout_with_several_envs():
    env = SerialEnv(2, ContinuousActionVecMockEnv)
    spec = env.action_spec[0]  # one env's box
    policy = CausalActionExploration(
        _actor(obs_dim=7, act_dim=7),
        spec,
        scorer=_scorer(spec=spec, obs_dim=7, num_samples=4),
        eps=0.5,
        explored_key="explored",
        generator=_gen(0),
    )
    rollout = env.rollout(5, policy)
    env.close()
    assert rollout["action"].shape == (2, 5, 7) and rollout["explored"].shape == (2, 5)
    assert (rollout["action"].abs() <= 1).all()


def test_errors():
    with pytest.raises(ValueError, match="needs a scorer"):
        CausalActionExploration(_actor(), SPEC)
    plain = CAIScorer(
        GaussianTransitionModel(OBS, ACT, 3, num_cells=8, depth=1), SPEC, num_samples=4
    )
    with pytest.raises(ValueError, match="write_candidates=True"):
        CausalActionExploration(_actor(), SPEC, scorer=plain)
    with pytest.raises(ValueError, match="eps must be a probability"):
        CausalActionExploration(_actor(), SPEC, eps=1.5, fraction_active=0.0)
    with pytest.raises(ValueError, match="fraction_active must be a probability"):
        CausalActionExploration(_actor(), SPEC, scorer=_scorer(), fraction_active=-0.1)
    with pytest.raises(ValueError, match="noise_std must be"):
        CausalActionExploration(_actor(), SPEC, fraction_active=0.0, noise_std=-1.0)
    other_box = Bounded(-2.0, 2.0, shape=(ACT,))
    with pytest.raises(ValueError, match="different action box"):
        CausalActionExploration(_actor(), other_box, scorer=_scorer())
    with pytest.raises(ValueError, match="Bounded"):
        CausalActionExploration(_actor(), Composite(action=SPEC), action_key="act")
    explore = CausalActionExploration(None, SPEC, scorer=_scorer(), eps=1.0)
    td = TensorDict({"action": torch.zeros(4, ACT), "observation": _obs(8)}, [])
    with pytest.raises(ValueError, match="same batch dims"):
        explore(td)
    assert torch.equal(td["action"], torch.zeros(4, ACT))  # nothing half-written
