"""torchrl's :class:`~torchrl.collectors.distributed.RayCollector` with a versioned weight sync.

Importing this module imports Ray (through torchrl's distributed collectors); build it through
:func:`torchrl_oc.collectors.make_collector` (``kind="ray"``), which imports it only then.

The learner's weights go to the workers as ``TensorDict.from_module(policy)``, all parameters
and buffers (the input normalisers included), through Ray's object store: put once, read by
every worker's :meth:`~torchrl_oc.collectors.worker.WorkerCollector.load_policy_weights`. A
sub-module given in ``versioned`` with a version counter (CAI-act's transition model inside the
exploration policy, with ``lambda: cai_trainer.train_calls``) is left out of an update unless
its counter moved since it was last sent to that worker: the CAI model is trained every 100
episodes, the actor after every episode.

Reference: CAI (Seitzer, Schölkopf & Martius 2021, https://arxiv.org/abs/2106.03443), whose
active exploration needs the transition model on every worker.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.collectors.distributed import RayCollector

from torchrl_oc.collectors.cluster import require_ray
from torchrl_oc.collectors.worker import WorkerCollector, policy_digest

__all__ = ["VersionedRayCollector"]


def _module_key(policy: nn.Module, module: nn.Module) -> tuple[str, ...]:
    for name, sub in policy.named_modules():
        if sub is module:
            if not name:
                raise ValueError(
                    "versioned= names the whole policy: give a sub-module (e.g. the CAI model)."
                )
            return tuple(name.split("."))
    raise ValueError(
        f"versioned= names a {type(module).__name__} that is not a sub-module of the policy: "
        "give the module the policy holds (e.g. policy.scorer.models['model'])."
    )


class VersionedRayCollector(RayCollector):
    """A :class:`~torchrl.collectors.distributed.RayCollector` whose
    :meth:`update_policy_weights_` sends versioned sub-modules only when their version moved.

    Args:
        create_env_fn (list of callables): one env constructor per worker (picklable).
        policy (nn.Module): the learner's policy; each worker gets a copy.

    Keyword Args:
        versioned (mapping nn.Module -> callable, optional): sub-modules of ``policy`` and a
            function returning each one's version (an int that changes whenever the learner
            changes the module).
        **kwargs: :class:`~torchrl.collectors.distributed.RayCollector` arguments
            (``frames_per_batch``, ``total_frames``, ``sync``, ``collector_kwargs`` ...). The
            remote collectors are :class:`~torchrl_oc.collectors.worker.WorkerCollector` s of
            one CPU each unless ``collector_class`` / ``remote_configs`` say otherwise.

    Attributes:
        last_update (dict): what the last :meth:`update_policy_weights_` sent: ``tensors``,
            ``bytes``, ``versioned_sent`` (the names of the versioned modules included) and
            ``workers``.
    """

    def __init__(
        self,
        create_env_fn: Sequence[Callable],
        policy: nn.Module,
        *,
        versioned: Mapping[nn.Module, Callable[[], int]] | None = None,
        **kwargs: Any,
    ) -> None:
        if not isinstance(policy, nn.Module):
            raise TypeError(
                f"The ray collector sends the policy's weights: give an nn.Module policy, got "
                f"{type(policy).__name__}."
            )
        self._versioned = {
            ".".join(key): (key, fn)
            for key, fn in ((_module_key(policy, m), fn) for m, fn in (versioned or {}).items())
        }
        kwargs.setdefault("collector_class", WorkerCollector)
        kwargs.setdefault("remote_configs", {"num_cpus": 1})
        # the weights travel through Ray's object store (update_policy_weights_ below), not
        # through torchrl's gloo-based RayWeightSyncScheme, whose fixed tensor layout cannot
        # leave a module out of an update
        kwargs["weight_sync_schemes"] = {}
        super().__init__(create_env_fn, policy, **kwargs)
        # BaseCollector.__len__ reads it; RayCollector (0.14.1) does not set it
        self.requested_frames_per_batch = self.frames_per_batch
        self._weight_sync_initialized = True
        self._sent_versions: list[dict[str, int]] = [{} for _ in self.remote_collectors]
        self.last_update: dict[str, Any] = {}

    def update_policy_weights_(
        self,
        policy_or_weights: TensorDictBase | nn.Module | None = None,
        *,
        worker_ids: int | Sequence[int] | None = None,
        **kwargs: Any,
    ) -> None:
        """Send the learner's weights (``TensorDict.from_module(policy)``) to the workers.

        Versioned sub-modules go only to the workers that have not received their current
        version. Call it after every learner update and after loading a checkpoint (the workers
        hold the weights the policy had when the collector was built).

        Args:
            policy_or_weights: the weights, or a module to take them from; defaults to the
                policy the collector was built with.

        Keyword Args:
            worker_ids (int or list of int, optional): the workers to update; defaults to all.
        """
        ray = require_ray()
        if policy_or_weights is None:
            policy_or_weights = self.policy
        if isinstance(policy_or_weights, nn.Module):
            weights = TensorDict.from_module(policy_or_weights)
        elif isinstance(policy_or_weights, TensorDictBase):
            weights = policy_or_weights
        else:
            raise TypeError(
                "update_policy_weights_ takes an nn.Module or TensorDict.from_module(module), "
                f"got {type(policy_or_weights).__name__}."
            )
        weights = weights.detach().cpu()
        if worker_ids is None:
            ids = list(range(len(self.remote_collectors)))
        else:
            ids = [worker_ids] if isinstance(worker_ids, int) else list(worker_ids)
        versions = {name: int(fn()) for name, (_, fn) in self._versioned.items()}
        # workers that need the same versioned modules share one object in the store
        groups: dict[tuple[str, ...], list[int]] = {}
        for i in ids:
            due = tuple(n for n in self._versioned if self._sent_versions[i].get(n) != versions[n])
            groups.setdefault(due, []).append(i)
        futures, sent, tensors, nbytes = [], set(), 0, 0
        for due, members in groups.items():
            skip = [self._versioned[n][0] for n in self._versioned if n not in due]
            part = weights.exclude(*skip) if skip else weights
            ref = ray.put(part)
            futures += [self.remote_collectors[i].load_policy_weights.remote(ref) for i in members]
            sent.update(due)
            tensors = max(tensors, len(list(part.keys(True, True))))
            nbytes = max(nbytes, part.bytes())
        ray.get(futures)
        for due, members in groups.items():
            for i in members:
                self._sent_versions[i].update({n: versions[n] for n in due})
        self.last_update = {
            "tensors": tensors,
            "bytes": nbytes,
            "versioned_sent": sorted(sent),
            "workers": ids,
        }

    def worker_digests(self, key=None) -> list[str]:
        """:func:`~torchrl_oc.collectors.worker.policy_digest` of each worker's policy (or of
        its sub-tree ``key``), computed on the worker."""
        ray = require_ray()
        return ray.get([c.policy_digest.remote(key) for c in self.remote_collectors])

    def exploration_seeds(self) -> list[int]:
        """Each worker's ``torch.initial_seed()``: distinct after :meth:`set_seed`."""
        ray = require_ray()
        return [s for c in self.remote_collectors for s in ray.get(c.exploration_seeds.remote())]

    def learner_digest(self, key=None) -> str:
        """The same digest of the learner's policy."""
        return policy_digest(self.policy, key)
