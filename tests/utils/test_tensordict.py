"""utils.tensordict: children with extra batch dims stored into named tensordicts."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from torchrl_oc.utils.tensordict import child_tensordict, set_child


def test_plain_set_fails_on_a_named_parent():
    # the tensordict behaviour these helpers exist for: if it changes, they can go
    parent = TensorDict({}, [4], names=["time"], device="cpu")  # as env.rollout() returns
    with pytest.raises(ValueError, match="dimension names"):
        parent.set("slots", TensorDict({"w": torch.zeros(4, 3)}, [4, 3]))


def test_set_child_names_leading_dims_and_keeps_unnamed_parents_plain():
    parent = TensorDict(
        {"next": TensorDict({}, [2, 4])}, [2, 4], names=["env", "time"], device="cpu"
    )
    child = TensorDict({"w": torch.zeros(2, 4, 3, 2)}, [2, 4, 3])
    set_child(parent, ("next", "slots"), child)
    assert parent["next", "slots"].names == ["env", "time", None]
    assert child.names == [None, None, None]  # the caller's child is not renamed
    plain = TensorDict({}, [4])
    set_child(plain, "slots", TensorDict({"w": torch.zeros(4, 3)}, [4, 3]))
    assert plain["slots"].batch_size == (4, 3)


def test_child_tensordict_checks_the_prefix():
    parent = TensorDict({}, [4], names=["time"], device="cpu")
    assert child_tensordict({}, parent, [4, 2]).names == ["time", None]
    with pytest.raises(ValueError, match=r"must start with it, got \(3, 2\)"):
        child_tensordict({}, parent, [3, 2])
