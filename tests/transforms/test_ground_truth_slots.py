"""GroundTruthSlots on MultiObjectRearrange: keys, values, specs, batched envs, masks, errors."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import SerialEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs

from torchrl_oc.envs import make_env
from torchrl_oc.transforms import GroundTruthSlots


def _env(n=2, **kw):
    return TransformedEnv(make_env("MultiObjectRearrange", n_objects=n, **kw), GroundTruthSlots())


@pytest.mark.parametrize("n", [1, 3])
def test_slots_are_the_true_state(n):
    env = _env(n)
    env.set_seed(0)
    td = env.rollout(5)
    slots = td["slots"]
    assert slots.shape == (5, n + 1)
    assert td["slots", "what"].shape == (5, n + 1, 5)  # 1 + max_objects, for any n
    assert td["slots", "what"].argmax(-1).eq(torch.arange(n + 1)).all()
    assert td["slots", "what"].sum(-1).eq(1).all()
    torch.testing.assert_close(td["slots", "where"][:, 0], td["observation"][:, :2])
    torch.testing.assert_close(td["slots", "where"][:, 1:], td["objects", "position"])
    torch.testing.assert_close(
        td["next", "slots", "where"][:, 1:], td["next", "objects", "position"]
    )
    assert td["slots", "present"].all() and td["slots", "present"].dtype == torch.bool
    torch.testing.assert_close(
        td["slots", "embedding"], torch.cat([td["slots", "what"], td["slots", "where"]], -1)
    )
    # the arm moves with the actions: where follows the state, not a constant
    assert not torch.allclose(td["next", "slots", "where"][-1, 0], td["slots", "where"][0, 0])
    check_env_specs(env)
    env.close()


def test_batched_env_specs():
    env = SerialEnv(2, lambda: _env(2))
    check_env_specs(env)
    td = env.rollout(3)
    assert td["slots"].shape == (2, 3, 3)
    env.close()
    env = TransformedEnv(
        SerialEnv(2, lambda: make_env("MultiObjectRearrange", n_objects=2)), GroundTruthSlots()
    )
    check_env_specs(env)
    assert env.rollout(2)["next", "slots", "where"].shape == (2, 2, 3, 2)
    env.close()


def test_masks_from_segmentation():
    env = TransformedEnv(
        make_env("MultiObjectRearrange", n_objects=2, segmentation=True, image_size=32),
        GroundTruthSlots(segmentation_key="segmentation"),
    )
    td = env.reset()
    mask, seg = td["slots", "mask"], td["segmentation"]
    assert mask.shape == (3, 32, 32)
    assert torch.equal(mask[0].bool(), seg == 3)  # the robot
    assert torch.equal(mask[1].bool(), seg == 1) and torch.equal(mask[2].bool(), seg == 2)
    assert mask.sum((-1, -2)).gt(0).all()  # every entity is visible from the top camera
    check_env_specs(env)
    env.close()


def test_goal_slots_and_replay_use():
    gt = GroundTruthSlots()
    td = TensorDict(
        {
            "observation": torch.randn(4, 22),
            "objects": TensorDict({"position": torch.randn(4, 2, 2)}, [4, 2]),
            "desired_goal": torch.randn(4, 2, 2),
        },
        [4],
    )
    out = gt(td.clone())  # forward on any tensordict, e.g. replay samples
    assert out["slots"].shape == (4, 3)
    goals = gt.goal_slots(td)
    assert goals.shape == (4, 2)
    assert goals["what"].argmax(-1).eq(torch.tensor([1, 2])).all()  # the pucks' identities
    torch.testing.assert_close(goals["where"], td["desired_goal"])
    no_arm = GroundTruthSlots(include_arm=False)(td.clone())
    assert (
        no_arm["slots"].shape == (4, 2)
        and no_arm["slots", "what"].argmax(-1).eq(torch.tensor([1, 2])).all()
    )


def test_bad_input():
    with pytest.raises(ValueError, match=r"needs 'observation'.*no \('objects', 'position'\)"):
        GroundTruthSlots()(TensorDict({"observation": torch.zeros(3)}))
    with pytest.raises(ValueError, match="max_objects=1; raise max_objects"):
        TransformedEnv(
            make_env("MultiObjectRearrange", n_objects=2), GroundTruthSlots(max_objects=1)
        ).reset()
    with pytest.raises(ValueError, match="max_objects must be a positive int"):
        GroundTruthSlots(max_objects=0)
