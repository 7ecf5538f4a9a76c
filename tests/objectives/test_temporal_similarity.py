"""Tests of torchrl_oc.objectives.temporal_similarity on hand-computed cases."""

import math

import pytest
import torch
from tensordict import TensorDict

from torchrl_oc.objectives import TemporalSimilarityLoss, temporal_similarity_targets


def _video(*frames):
    return torch.tensor(frames, dtype=torch.float32)  # [T, N, F]


def test_targets_mask_negative_similarities():
    # frame t: patches e1, e2; frame t+1: e1, -e1. A = [[1, -1], [0, 0]]
    h = _video([[1, 0], [0, 1]], [[1, 0], [-1, 0]])
    for tau in (0.075, 1.0):
        p = temporal_similarity_targets(h, temperature=tau)
        torch.testing.assert_close(p, torch.tensor([[[1.0, 0.0], [0.5, 0.5]]]))


def test_targets_softmax_with_temperature_of_cosine_similarities():
    c, s = math.cos(math.pi / 3), math.sin(math.pi / 3)
    # scaled features: cosine similarity does not see the norm
    h = _video([[3.0, 0.0], [0.0, 0.5]], [[2.0, 0.0], [c, s]])
    tau = 0.25
    p = temporal_similarity_targets(h, temperature=tau)[0]
    row0 = torch.tensor([1.0 / tau, c / tau]).softmax(0)  # A_00 = 1, A_01 = cos 60
    row1 = torch.tensor([0.0, s / tau]).softmax(0)  # A_10 = 0, A_11 = sin 60
    torch.testing.assert_close(p, torch.stack((row0, row1)))
    # all similarities negative: the row is uniform
    p = temporal_similarity_targets(_video([[1.0, 0.0], [1.0, 0.0]], [[-1.0, 0.0], [-1.0, -0.1]]))
    torch.testing.assert_close(p, torch.full((1, 2, 2), 0.5))


def test_loss_is_the_cross_entropy_to_the_targets():
    h = _video([[1, 0], [0, 1]], [[1, 0], [-1, 0]])  # P = [[1, 0], [.5, .5]]
    loss_fn = TemporalSimilarityLoss(temperature=0.1)
    uniform = torch.zeros(2, 2, 2)
    td = TensorDict(features=h, similarity_logits=uniform, batch_size=[])
    torch.testing.assert_close(loss_fn(td)["loss_similarity"], torch.tensor(math.log(2)))
    # the best prediction is log P: the loss is then the targets' entropy (0 and log 2)
    best = torch.tensor([[[0.0, float("-inf")], [0.0, 0.0]], [[0.0, 0.0], [0.0, 0.0]]])
    td["similarity_logits"] = best
    torch.testing.assert_close(loss_fn(td)["loss_similarity"], torch.tensor(math.log(2) / 2))
    # confident in the right patch for row 0: CE = log(1 + e^-10)
    td["similarity_logits"] = torch.tensor([[[10.0, 0.0], [0.0, 0.0]], [[0.0, 0.0], [0.0, 0.0]]])
    expected = (math.log1p(math.exp(-10)) + math.log(2)) / 2
    torch.testing.assert_close(loss_fn(td)["loss_similarity"], torch.tensor(expected))
    # predictions for the T - shift source frames only are accepted too
    td["similarity_logits"] = best[:1]
    torch.testing.assert_close(loss_fn(td)["loss_similarity"], torch.tensor(math.log(2) / 2))


def test_random_predictions_never_beat_the_entropy():
    g = torch.Generator().manual_seed(0)
    h = torch.randn(3, 4, 9, 6, generator=g)  # [*B, T, N, F]
    loss_fn = TemporalSimilarityLoss(temperature=0.2, reduction="none")
    p = temporal_similarity_targets(h, temperature=0.2)
    entropy = -torch.where(p > 0, p * p.log(), torch.zeros_like(p)).sum(-1).mean((-2, -1))
    logits = torch.randn(3, 4, 9, 9, generator=g, requires_grad=True)
    td = TensorDict(features=h, similarity_logits=logits, batch_size=[3])
    loss = loss_fn(td)["loss_similarity"]
    assert loss.shape == (3,) and (loss > entropy).all()
    loss.sum().backward()
    assert logits.grad is not None and logits.grad[:, -1].abs().sum() == 0  # last frame unused


def test_shift_compares_frames_k_apart():
    g = torch.Generator().manual_seed(1)
    h = torch.randn(2, 3, 5, 4, generator=g)
    logits = torch.randn(2, 3, 5, 5, generator=g)
    td = TensorDict(features=h, similarity_logits=logits, batch_size=[2])
    two = TemporalSimilarityLoss(shift=2, temperature=0.5)(td)["loss_similarity"]
    td_02 = TensorDict(features=h[:, [0, 2]], similarity_logits=logits[:, [0, 2]], batch_size=[2])
    one = TemporalSimilarityLoss(shift=1, temperature=0.5)(td_02)["loss_similarity"]
    torch.testing.assert_close(two, one)


def test_bad_inputs_are_named():
    td = TensorDict(
        features=torch.randn(2, 3, 5, 4), similarity_logits=torch.zeros(2, 3, 5, 4), batch_size=[2]
    )
    with pytest.raises(ValueError, match="outputs N = 5 logits per patch"):
        TemporalSimilarityLoss()(td)
    td["similarity_logits"] = torch.zeros(2, 3, 5, 5)
    with pytest.raises(ValueError, match="needs at least 4"):
        TemporalSimilarityLoss(shift=3)(td)
    with pytest.raises(ValueError, match="temperature must be a positive"):
        TemporalSimilarityLoss(temperature=0.0)
