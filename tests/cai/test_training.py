"""Tests of torchrl_oc.cai.training.fit_transition_model on real Slide1D transitions."""

from __future__ import annotations

import pytest
import torch

from torchrl_oc.cai.datasets import make_slide1d_detection_data, split_episodes
from torchrl_oc.cai.training import fit_transition_model
from torchrl_oc.modules.transition_model import GaussianTransitionModel
from torchrl_oc.objectives.transition import TransitionModelLoss


@pytest.fixture(scope="module")
def slide_data():
    data = make_slide1d_detection_data(num_episodes=60, batch_size=60, seed=0)
    return split_episodes(data, held_out_fraction=0.25, seed=0)


def _loss(seed: int = 0) -> TransitionModelLoss:
    torch.manual_seed(seed)
    model = GaussianTransitionModel(
        4, 1, 1, num_cells=64, depth=2, activation_class=torch.nn.ReLU, min_var=1e-4
    )
    return TransitionModelLoss(model, target_scale=10.0)


def _nll(loss_fn, data) -> float:
    loss_fn.eval()
    with torch.no_grad():
        return float(loss_fn(data.reshape(-1))["loss_transition"])


def test_loss_decreases_and_eval_mode(slide_data):
    train, val = slide_data
    loss_fn = _loss()
    before_train, before_val = _nll(loss_fn, train), _nll(loss_fn, val)
    history = fit_transition_model(loss_fn, train, epochs=15, batch_size=100)
    assert not loss_fn.training
    assert not loss_fn.transition_model.training
    n = train.numel()
    assert history["steps"] == 15 * (n // 100)
    assert history["epochs_run"] == 15
    assert len(history["train_nll_per_epoch"]) == 15
    assert history["final_train_nll"] == history["train_nll_per_epoch"][-1]
    assert "validation_nll_per_epoch" not in history
    # a real fit: far below the untrained model on train and on held-out episodes
    assert _nll(loss_fn, train) < before_train - 1.0
    assert _nll(loss_fn, val) < before_val - 1.0
    assert history["train_nll_per_epoch"][-1] < history["train_nll_per_epoch"][0]


def test_seeded_reproducible_and_seed_matters(slide_data):
    train, _ = slide_data

    def run(shuffle_seed):
        loss_fn = _loss(seed=1)
        history = fit_transition_model(loss_fn, train, epochs=3, batch_size=128, seed=shuffle_seed)
        return history, [p.detach().clone() for p in loss_fn.parameters()]

    h1, p1 = run(0)
    h2, p2 = run(0)
    h3, p3 = run(1)
    assert h1["train_nll_per_epoch"] == h2["train_nll_per_epoch"]
    assert all(torch.equal(a, b) for a, b in zip(p1, p2))
    assert not all(torch.equal(a, b) for a, b in zip(p1, p3))


def test_batch_shape_is_flattened(slide_data):
    train, _ = slide_data
    flat = train.reshape(-1)
    h_nd = fit_transition_model(_loss(seed=2), train, epochs=2, batch_size=90)
    h_1d = fit_transition_model(_loss(seed=2), flat, epochs=2, batch_size=90)
    assert h_nd["train_nll_per_epoch"] == h_1d["train_nll_per_epoch"]


def test_validation_history_and_restore_best(slide_data):
    train, val = slide_data
    loss_fn = _loss(seed=3)
    history = fit_transition_model(
        loss_fn,
        train,
        epochs=8,
        batch_size=100,
        lr_schedule="constant",
        lr=3e-3,
        validation_data=val,
        restore_best=True,
    )
    vals = history["validation_nll_per_epoch"]
    assert len(vals) == 8
    assert history["best_epoch"] == min(range(8), key=vals.__getitem__)
    assert history["best_validation_nll"] == min(vals)
    # the returned model is the best-validation one (restored or last)
    assert _nll(loss_fn, val) == pytest.approx(min(vals), abs=1e-4)
    assert history["restored_best"] == (history["best_epoch"] != 7)


def test_patience_stops_early(slide_data):
    train, val = slide_data
    # a huge constant lr makes the validation NLL stop improving quickly
    history = fit_transition_model(
        _loss(seed=4),
        train,
        epochs=60,
        batch_size=100,
        lr=0.5,
        lr_schedule="constant",
        validation_data=val,
        patience=2,
    )
    assert history["epochs_run"] < 60
    assert history["epochs_run"] == history["best_epoch"] + 3
    assert len(history["validation_nll_per_epoch"]) == history["epochs_run"]


def test_weight_decay_shrinks_weights(slide_data):
    train, _ = slide_data

    def weight_norm(wd):
        loss_fn = _loss(seed=5)
        fit_transition_model(loss_fn, train, epochs=3, batch_size=100, weight_decay=wd)
        return sum(p.norm() ** 2 for p in loss_fn.parameters()).sqrt()

    assert weight_norm(5.0) < weight_norm(0.0)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"epochs": 0}, "epochs"),
        ({"epochs": 2, "batch_size": 0}, "batch_size"),
        ({"epochs": 2, "lr_schedule": "linear"}, "lr_schedule"),
        ({"epochs": 2, "restore_best": True}, "validation_data"),
        ({"epochs": 2, "patience": 3}, "validation_data"),
    ],
)
def test_errors(slide_data, kwargs, match):
    train, _ = slide_data
    with pytest.raises(ValueError, match=match):
        fit_transition_model(_loss(), train, **kwargs)


def test_empty_data_errors(slide_data):
    train, _ = slide_data
    with pytest.raises(ValueError, match="no transitions"):
        fit_transition_model(_loss(), train[:0], epochs=1)
    with pytest.raises(ValueError, match="validation_data"):
        fit_transition_model(_loss(), train, epochs=1, validation_data=train[:0])
    with pytest.raises(TypeError, match="TensorDict"):
        fit_transition_model(_loss(), {"observation": torch.zeros(3, 4)}, epochs=1)
