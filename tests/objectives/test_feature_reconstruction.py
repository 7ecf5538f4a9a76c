"""Tests of torchrl_oc.objectives.feature_reconstruction."""

import pytest
import torch
from tensordict import TensorDict

from torchrl_oc.objectives import FeatureReconstructionLoss


def test_hand_cases_and_detached_target():
    features = torch.randn(2, 3, 16, 8, requires_grad=True)  # [*B, T, N, F]: any batch shape
    recon = torch.zeros(2, 3, 16, 8, requires_grad=True)
    td = TensorDict(features=features, recon_features=recon, batch_size=[2, 3])
    loss = FeatureReconstructionLoss()(td)["loss_feature"]
    torch.testing.assert_close(loss, features.detach().square().mean())
    loss.backward()
    assert features.grad is None and recon.grad is not None
    none = FeatureReconstructionLoss(reduction="none", weight=0.5)(td)["loss_feature"]
    assert none.shape == (2, 3)
    torch.testing.assert_close(none, 0.5 * features.detach().square().mean((-2, -1)))


def test_shape_mismatch_is_named():
    td = TensorDict(
        features=torch.zeros(2, 16, 8), recon_features=torch.zeros(2, 9, 8), batch_size=[2]
    )
    with pytest.raises(ValueError, match="FeatureReconstructionLoss.*same size"):
        FeatureReconstructionLoss()(td)
    with pytest.raises(ValueError, match="weight must be a non-negative"):
        FeatureReconstructionLoss(weight=-1.0)
