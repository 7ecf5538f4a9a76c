"""Tests of torchrl_oc.objectives.combined.CombinedLoss."""

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from torchrl_oc.objectives import (
    CombinedLoss,
    FeatureReconstructionLoss,
    PixelReconstructionLoss,
    TemporalSimilarityLoss,
)


class _Decoder(torch.nn.Module):
    """A linear map of the features to reconstructions and similarity logits (for the test)."""

    def __init__(self, f, n):
        super().__init__()
        self.recon = torch.nn.Linear(f, f)
        self.sim = torch.nn.Linear(f, n)
        self.calls = 0

    def forward(self, features):
        self.calls += 1
        return self.recon(features), self.sim(features)


def test_weighted_sum_on_one_model_pass():
    torch.manual_seed(0)
    net = _Decoder(8, 6)
    model = TensorDictModule(net, ["features"], ["recon_features", "similarity_logits"])
    sim = TemporalSimilarityLoss(temperature=0.1)
    rec = FeatureReconstructionLoss(weight=0.1)
    loss_fn = CombinedLoss(sim, rec, model=model)
    td = TensorDict(features=torch.randn(4, 3, 6, 8), batch_size=[4])
    out = loss_fn(td)
    assert net.calls == 1 and set(out.keys()) == {"loss_similarity", "loss_feature"}
    filled = model(td.copy())
    torch.testing.assert_close(out["loss_similarity"], sim(filled)["loss_similarity"])
    torch.testing.assert_close(
        out["loss_feature"], 0.1 * FeatureReconstructionLoss()(filled)["loss_feature"]
    )
    sum(out.values()).backward()
    assert net.sim.weight.grad is not None and net.recon.weight.grad is not None
    assert loss_fn.in_keys == ["features"]


def test_bad_combinations_are_refused():
    model = TensorDictModule(torch.nn.Identity(), ["a"], ["b"])
    with pytest.raises(ValueError, match="built with its own model"):
        CombinedLoss(PixelReconstructionLoss(model))
    with pytest.raises(ValueError, match="same keys"):
        CombinedLoss(PixelReconstructionLoss(), PixelReconstructionLoss(weight=2.0))
    with pytest.raises(ValueError, match="at least one"):
        CombinedLoss()
