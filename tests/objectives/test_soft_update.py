"""FlatSoftUpdate moves the targets exactly as torchrl's SoftUpdate does."""

from __future__ import annotations

import pytest
import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import DDPGLoss, SACLoss, SoftUpdate

from torchrl_oc.objectives import FlatSoftUpdate


def _loss(kind):
    torch.manual_seed(3)
    actor = TensorDictModule(MLP(in_features=5, out_features=2), ["observation"], ["action"])
    critic = ValueOperator(MLP(in_features=7, out_features=1), ["observation", "action"])
    if kind == "ddpg":
        return DDPGLoss(actor, critic, delay_actor=True, delay_value=True)
    policy = ProbabilisticActor(  # SAC: twin target critics
        TensorDictModule(
            nn.Sequential(MLP(in_features=5, out_features=4), NormalParamExtractor()),
            ["observation"],
            ["loc", "scale"],
        ),
        in_keys=["loc", "scale"],
        distribution_class=TanhNormal,
        return_log_prob=True,
    )
    return SACLoss(policy, critic, num_qvalue_nets=2, delay_qvalue=True, target_entropy=-2.0)


def _targets(loss):
    return {k: v.clone() for k, v in loss.state_dict().items() if k.startswith("target_")}


@pytest.mark.parametrize("kind", ["ddpg", "sac"])
def test_flat_soft_update_is_torchrls_bit_for_bit(kind):
    results = []
    for updater_class in (SoftUpdate, FlatSoftUpdate):
        loss = _loss(kind)
        updater = updater_class(loss, tau=0.05)
        gen = torch.Generator().manual_seed(0)
        start = _targets(loss)
        for _ in range(3):  # the online networks learn, the targets follow
            with torch.no_grad():
                for p in loss.parameters():
                    p.add_(torch.randn(p.shape, generator=gen))
            updater.step()
        results.append(_targets(loss))
    stock, flat = results
    assert stock.keys() == flat.keys() and stock
    assert any(not torch.equal(stock[k], start[k]) for k in stock)
    for key in stock:
        assert torch.equal(stock[key], flat[key]), key
