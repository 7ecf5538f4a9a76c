"""SlotTransitionLoss: the masked Gaussian NLL over entities present at t and seen at t+1."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict

from torchrl_oc.modules import SlotTransitionModel
from torchrl_oc.objectives import SlotTransitionLoss


def _batch(n=16, entities=3, f=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    present = torch.rand(n, entities, generator=g) < 0.7
    seen = torch.rand(n, entities, generator=g) < 0.7
    return TensorDict(
        {
            "entity_observation": torch.rand(n, entities * 5, generator=g),
            "action": torch.rand(n, 2, generator=g) * 2 - 1,
            "entities": {"state": torch.randn(n, entities, f, generator=g), "present": present},
            "next": {"entities": {"state": torch.randn(n, entities, f, generator=g), "seen": seen}},
        },
        [n],
    )


def test_the_loss_is_the_mean_nll_of_the_counted_entities():
    model = SlotTransitionModel(3, 5, 2, 2, num_cells=16, depth=1)
    loss_fn = SlotTransitionLoss(model, target_scale=5.0)
    batch = _batch()
    out = loss_fn(batch)
    loc, scale = model.loc_scale(batch["entity_observation"], batch["action"])
    target = (batch["next", "entities", "state"] - batch["entities", "state"])[..., :2] * 5.0
    var = scale.double() ** 2
    nll = 0.5 * (math.log(2 * math.pi) + var.log() + (target - loc).double() ** 2 / var).sum(-1)
    mask = batch["entities", "present"] & batch["next", "entities", "seen"]
    assert int(out["num_entities"]) == int(mask.sum())
    assert torch.allclose(out["loss_transition"].double(), nll[mask].mean(), atol=1e-5)
    none = SlotTransitionLoss(model, target_scale=5.0, reduction="none")(batch)
    assert none["loss_transition"].shape == (16, 3)
    assert (none["loss_transition"][~mask] == 0).all()
    total = SlotTransitionLoss(model, target_scale=5.0, reduction="sum")(batch)
    assert torch.allclose(total["loss_transition"].double(), nll[mask].sum(), atol=1e-4)


def test_entities_absent_at_t_or_unseen_at_t_plus_1_do_not_count():
    model = SlotTransitionModel(3, 5, 2, 2, num_cells=16, depth=1)
    loss_fn = SlotTransitionLoss(model)
    batch = _batch(seed=1)
    mask = batch["entities", "present"] & batch["next", "entities", "seen"]
    base = loss_fn(batch)["loss_transition"]
    moved = batch.clone()
    moved["next", "entities", "state"][~mask] = 1e6  # masked targets: anything
    assert torch.equal(loss_fn(moved)["loss_transition"], base)
    moved["next", "entities", "state"][mask] += 1.0
    assert not torch.equal(loss_fn(moved)["loss_transition"], base)
    loss_fn(batch)["loss_transition"].backward()
    assert all(p.grad is not None for p in model.parameters())


def test_wrong_shapes_and_options_are_rejected():
    model = SlotTransitionModel(2, 5, 2, 2, num_cells=8, depth=1)  # 2 entities, data has 3
    batch = _batch(entities=3)
    batch["entity_observation"] = batch["entity_observation"][:, :10]
    with pytest.raises(ValueError, match="same N"):
        SlotTransitionLoss(model)(batch)
    with pytest.raises(ValueError, match="reduction"):
        SlotTransitionLoss(model, reduction="max")
