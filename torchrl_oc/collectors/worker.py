"""The collector that runs on each remote worker, and a digest of a policy's weights.

:class:`WorkerCollector` is torchrl's single-process :class:`~torchrl.collectors.Collector` with
three additions that a learner calls remotely: :meth:`~WorkerCollector.load_policy_weights`
(weights as a :class:`~tensordict.TensorDict` from
:meth:`~tensordict.TensorDict.from_module`, possibly a part of them),
:meth:`~WorkerCollector.policy_digest` (a checksum of the worker's policy, to check a sync) and a
:meth:`~WorkerCollector.set_seed` that also seeds the worker's torch and numpy generators with
its env seed, as torchrl's multi-process workers do (``RayCollector.set_seed`` seeds the envs
only, so every worker would otherwise explore with torch's default seed).

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> a, b = torch.nn.Linear(3, 2), torch.nn.Linear(3, 2)
    >>> policy_digest(a) == policy_digest(b)
    False
    >>> _ = TensorDict.from_module(a).data.to_module(b, inplace=True)
    >>> policy_digest(a) == policy_digest(b)
    True
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence

import numpy as np
import torch
from tensordict import NestedKey, TensorDict, TensorDictBase
from torch import nn
from torchrl.collectors import Collector

__all__ = ["WorkerCollector", "policy_digest"]


def policy_digest(module: nn.Module | TensorDictBase, key: NestedKey | None = None) -> str:
    """SHA-256 of a module's parameters and buffers (names, dtypes, shapes and values).

    Args:
        module: the module, or its weights as a TensorDict (``TensorDict.from_module``).
        key (NestedKey, optional): digest only this sub-tree of the weights, e.g.
            ``("scorer", "models", "model")``.

    Returns:
        str: the hex digest; equal digests mean bit-equal weights.
    """
    weights = module if isinstance(module, TensorDictBase) else TensorDict.from_module(module)
    if key is not None:
        weights = weights.get(key)
    flat = weights.flatten_keys(".")
    h = hashlib.sha256()
    for name in sorted(flat.keys()):
        t = flat.get(name).detach().cpu().contiguous()
        h.update(f"{name}|{t.dtype}|{tuple(t.shape)}|".encode())
        h.update(t.view(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


class WorkerCollector(Collector):
    """A :class:`~torchrl.collectors.Collector` a learner can load weights into and check.

    Built by :class:`~torchrl_oc.collectors.ray_collector.VersionedRayCollector` on each Ray
    worker (``collector_class=WorkerCollector``); works the same in one process.

    Examples:
        >>> import functools, torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl_oc.envs import make_env
        >>> env = make_env("Slide1D")
        >>> policy = TensorDictModule(
        ...     torch.nn.Linear(env.observation_spec["observation"].shape[-1], 1),
        ...     in_keys=["observation"], out_keys=["action"])
        >>> c = WorkerCollector(env, policy, frames_per_batch=10, total_frames=10,
        ...                     auto_register_policy_transforms=False)
        >>> _ = c.set_seed(0)
        >>> learner = TensorDict.from_module(policy).data.clone().apply(lambda t: t + 1)
        >>> [str(k) for k in c.load_policy_weights(learner)]
        ["('module', 'weight')", "('module', 'bias')"]
        >>> c.policy_digest() == policy_digest(learner)
        True
        >>> c.shutdown()
    """

    def load_policy_weights(self, weights: TensorDictBase) -> list[NestedKey]:
        """Copy ``weights`` (all or part of ``TensorDict.from_module(policy)``) into the policy.

        Returns:
            list: the keys written.

        Raises:
            KeyError: a key of ``weights`` that the policy does not have.
        """
        own = TensorDict.from_module(self.policy)
        keys = list(weights.keys(True, True))
        unknown = [k for k in keys if k not in own.keys(True, True)]
        if unknown:
            raise KeyError(
                f"The weights hold {len(unknown)} entries the worker's policy lacks (first: "
                f"{unknown[0]!r}): the learner and the workers must build the same policy."
            )
        with torch.no_grad():
            weights.to_module(self.policy, inplace=True)
        return keys

    def policy_digest(self, key: NestedKey | None = None) -> str:
        """:func:`policy_digest` of this worker's policy (or of its sub-tree ``key``)."""
        return policy_digest(self.policy, key)

    def set_seed(self, seed: int, static_seed: bool = False) -> int:
        """Seed the envs, and torch's and numpy's global generators of this process."""
        torch.manual_seed(seed)
        np.random.seed(seed % 2**32)
        return super().set_seed(seed, static_seed=static_seed)

    def __repr__(self) -> str:
        # short: Ray prefixes every log line of an actor with its repr
        return f"{type(self).__name__}(worker={getattr(self, 'worker_idx', None)})"

    def exploration_seeds(self) -> Sequence[int]:
        """``torch.initial_seed()`` of this process (the seed :meth:`set_seed` gave it)."""
        return [torch.initial_seed()]
