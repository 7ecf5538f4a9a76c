"""SlotTransitionModel: shapes, permutation equivariance, masking of absent entities, CAI on
every entity from one set-model call, and a small real training run."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded

from torchrl_oc.cai.scorer import CAIScorer
from torchrl_oc.cai.training import fit_transition_model
from torchrl_oc.modules import SlotTransitionModel
from torchrl_oc.objectives import SlotTransitionLoss
from torchrl_oc.transforms import entity_observation


@pytest.fixture
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _obs(batch, n, e, seed=0, p_present=0.7):
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(*batch, n, e, generator=g)
    obs[..., 0] = (torch.rand(*batch, n, generator=g) < p_present).float()
    return obs


def test_any_batch_shape_and_broadcast_actions():
    model = SlotTransitionModel(4, 5, 2, 3, num_cells=16, depth=1)
    obs = _obs((3, 2), 4, 5).reshape(3, 2, 20)
    loc, scale = model.loc_scale(obs, torch.rand(3, 2, 2))
    assert loc.shape == scale.shape == (3, 2, 4, 3)
    assert (scale > 0).all()
    # one observation, K actions (the CAI scorer's call)
    loc, _ = model.loc_scale(obs[:, :1], torch.rand(3, 7, 2))
    assert loc.shape == (3, 7, 4, 3)


def test_permutation_equivariant_and_absent_entities_do_not_matter():
    model = SlotTransitionModel(4, 5, 2, 2, num_cells=16, depth=2).eval()
    obs = _obs((6,), 4, 5)
    obs[:, 3, 0] = 0.0  # entity 3 absent everywhere
    action = torch.rand(6, 2)
    loc, scale = model.loc_scale(obs.reshape(6, 20), action)
    perm = torch.tensor([3, 1, 0, 2])
    loc_p, scale_p = model.loc_scale(obs[:, perm].reshape(6, 20), action)
    assert torch.allclose(loc_p, loc[:, perm], atol=1e-5)
    assert torch.allclose(scale_p, scale[:, perm], atol=1e-5)
    changed = obs.clone()
    changed[:, 3, 1:] = 100.0  # an absent entity's features are ignored by the others
    loc_c, _ = model.loc_scale(changed.reshape(6, 20), action)
    assert torch.allclose(loc_c[:, :3], loc[:, :3], atol=1e-5)


def test_entity_models_score_each_entity_as_separate_scorers_would():
    model = SlotTransitionModel(3, 4, 2, 2, num_cells=16, depth=1)
    spec = Bounded(-1.0, 1.0, (2,))
    obs = _obs((10,), 3, 4).reshape(10, 12)
    kw = {"num_samples": 16, "observation_key": "entity_observation", "chunk_size": 4}
    together = CAIScorer(model.entity_models(["agent", "a", "b"]), spec, seed=1, **kw)
    scores = together.score(obs)
    for j, name in enumerate(["agent", "a", "b"]):
        alone = CAIScorer(model.entity_models()[f"entity{j}"], spec, seed=1, **kw).score(obs)
        assert torch.allclose(scores[("cai", name)], alone["cai_score"], atol=1e-6)
    model.clear_cache()
    with pytest.raises(ValueError, match="3 distinct names"):
        model.entity_models(["a", "a", "b"])


def _pushing_data(n, g):
    """Entity 0 (the agent) moves by 0.1 a; entity 1 moves with it when it lies to the agent's
    right (x larger), and stays put otherwise."""
    agent, obj = torch.rand(n, 2, generator=g) * 2 - 1, torch.rand(n, 2, generator=g) * 2 - 1
    near = obj[:, 0] > agent[:, 0]
    action = torch.rand(n, 2, generator=g) * 2 - 1
    close = near[:, None]
    nxt_agent, nxt_obj = agent + 0.1 * action, obj + torch.where(close, 0.1 * action, 0.0)
    ident = torch.tensor([[1.0, 0.0], [0.0, 1.0]]).expand(n, 2, 2)
    state = torch.cat((torch.stack((agent, obj), 1), ident), -1)
    nxt = torch.cat((torch.stack((nxt_agent, nxt_obj), 1), ident), -1)
    ones, age = torch.ones(n, 2, dtype=torch.bool), torch.zeros(n, 2, dtype=torch.long)
    td = TensorDict(
        {
            "entity_observation": entity_observation(state, ones, age, 0),
            "action": action,
            "entities": {"state": state, "present": ones},
            "next": {"entities": {"state": nxt, "seen": ones}},
        },
        [n],
    )
    return td, close.squeeze(-1)


def test_trained_on_pushes_cai_finds_the_pushed_entity(one_thread):
    g = torch.Generator().manual_seed(0)
    torch.manual_seed(0)
    train, _ = _pushing_data(3000, g)
    test, close = _pushing_data(400, g)
    model = SlotTransitionModel(2, 7, 2, 2, num_cells=32, depth=2, min_var=1e-4)
    loss = SlotTransitionLoss(model, target_scale=10.0)
    history = fit_transition_model(loss, train, epochs=25, batch_size=128, lr=3e-3)
    assert history["train_nll_per_epoch"][-1] < history["train_nll_per_epoch"][0] - 2
    scorer = CAIScorer(
        model.entity_models(["agent", "object"]),
        Bounded(-1.0, 1.0, (2,)),
        num_samples=32,
        observation_key="entity_observation",
        seed=0,
    )
    scores = scorer.score(test["entity_observation"])
    obj = scores[("cai", "object")].squeeze(-1)
    assert obj[close].mean() > 2 * obj[~close].mean()
    assert scores[("cai", "agent")].mean() > obj[~close].mean()


def test_bad_input_is_rejected():
    model = SlotTransitionModel(3, 4, 2, 2, num_cells=8, depth=1)
    with pytest.raises(ValueError, match="3 entities of 4 features"):
        model.loc_scale(torch.zeros(5, 10), torch.zeros(5, 2))
    with pytest.raises(ValueError, match="Action last dim"):
        model.loc_scale(torch.zeros(5, 12), torch.zeros(5, 3))
    with pytest.raises(ValueError, match="do not broadcast"):
        model.loc_scale(torch.zeros(5, 12), torch.zeros(4, 2))
    with pytest.raises(ValueError, match="num_entities"):
        SlotTransitionModel(0, 4, 2, 2)
