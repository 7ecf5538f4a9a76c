"""Sub-tensordicts with extra batch dimensions that fit into a named parent.

``env.rollout()`` names its time dimension (``names=["time"]``), and tensordict refuses to store
a child whose dimension names do not extend the parent's: ``td.set("slots", TensorDict(...,
batch_size=[T, K]))`` raises ``ValueError: the length of the dimension names must equate the
tensordict batch_dims attribute``. Every component that writes a sub-tensordict with extra batch
dimensions (slots ``[*B, K]``, goals ``[*B, N]``) stores it with :func:`set_child` (or builds it
with :func:`child_tensordict`), which copies the parent's names and leaves the extra dimensions
unnamed.

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> rollout = TensorDict({"obs": torch.zeros(4, 3)}, [4], names=["time"], device="cpu")
    >>> slots = child_tensordict({"where": torch.zeros(4, 5, 2)}, rollout, [4, 5])
    >>> rollout.set("slots", slots)["slots"].names
    ['time', None]
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
from tensordict import TensorDict, TensorDictBase

__all__ = ["child_tensordict", "set_child"]


def child_tensordict(
    source: Mapping[str, torch.Tensor | TensorDictBase],
    parent: TensorDictBase,
    batch_size: Sequence[int],
    device: torch.device | str | None = None,
) -> TensorDict:
    """``TensorDict(source, batch_size)`` named like ``parent`` on its leading dimensions.

    Args:
        source: the entries.
        parent: the tensordict the result will be stored in; its ``batch_size`` must be a prefix
            of ``batch_size``.
        batch_size: the child's batch size: ``parent.batch_size`` plus the extra dimensions.
        device: the child's device (default: the parent's).
    """
    batch_size = torch.Size(batch_size)
    lead = parent.batch_size
    if batch_size[: len(lead)] != lead:
        raise ValueError(
            f"a child of a tensordict with batch size {tuple(lead)} must start with it, "
            f"got {tuple(batch_size)}"
        )
    device = parent.device if device is None else device
    names = None
    parent_names = _names(parent)
    if parent_names is not None and any(n is not None for n in parent_names):
        names = [*parent_names, *([None] * (len(batch_size) - len(lead)))]
    return TensorDict(source, batch_size=batch_size, device=device, names=names)


def _names(td: TensorDictBase) -> list | None:
    try:
        return list(td.names)
    except (RuntimeError, ValueError, AttributeError):  # e.g. lazy stacks with mixed names
        return None


def set_child(parent: TensorDictBase, key, child: TensorDictBase) -> TensorDictBase:
    """``parent.set(key, child)``, first naming ``child``'s leading dimensions like its new parent.

    ``child`` keeps its extra dimensions unnamed. Works for nested keys (the container at
    ``key[:-1]`` gives the names) and for unnamed parents (then it is a plain ``set``).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> rollout = TensorDict({"next": TensorDict({}, [4])}, [4], names=["time"], device="cpu")
        >>> slots = TensorDict({"where": torch.zeros(4, 5, 2)}, [4, 5])
        >>> set_child(rollout, ("next", "slots"), slots)["next", "slots"].names
        ['time', None]
    """
    if isinstance(key, tuple) and len(key) > 1:
        container = parent.get(key[:-1], None)
        container = parent if container is None else container
    else:
        container = parent
    names = _names(container)
    if (
        isinstance(child, TensorDictBase)
        and names is not None
        and any(n is not None for n in names)
        and child.batch_size[: container.batch_dims] == container.batch_size
    ):
        child_names = _names(child)
        wanted = [*names, *([None] * (child.batch_dims - len(names)))]
        if child_names != wanted:
            child = child.clone(False) if child is not None else child
            child.names = wanted
    return parent.set(key, child)
