"""One constructor for the three ways of collecting: in this process, in local worker processes,
or on a Ray cluster.

=========  ============================================================================
``kind``   what steps the ``num_workers`` envs
=========  ============================================================================
``local``  this process: torchrl's :class:`~torchrl.collectors.Collector` (a
           :class:`~torchrl.envs.SerialEnv` for several envs)
``multi``  one process per env on this machine: :class:`~torchrl.collectors.MultiSyncCollector`
``ray``    one Ray actor (one CPU) per env, on the cluster at ``RAY_ADDRESS`` or on a local
           cluster started for them: :class:`~torchrl_oc.collectors.ray_collector.VersionedRayCollector`
           (torchrl's :class:`~torchrl.collectors.distributed.RayCollector`, ``sync=True``)
=========  ============================================================================

Every kind yields batches of shape ``[num_workers, frames_per_batch // num_workers]`` (one row
per env; ``[frames_per_batch]`` for one ``local`` env, as torchrl's ``Collector``) from the same
env factories and policy, so a training loop does not depend on the kind. ``update_policy_weights_()`` sends the learner's weights to ``multi`` and ``ray`` workers
(a no-op for ``local``, which runs the learner's policy object itself); call it after each
learner update and after loading a checkpoint. ``set_seed(seed)`` seeds each worker's envs and,
for ``multi`` and ``ray``, its torch generator with a different seed (per-worker exploration).
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Literal

import torch
from torch import nn
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.envs import EnvBase, SerialEnv

from torchrl_oc.collectors.cluster import init_ray, require_ray

__all__ = [
    "COLLECTOR_CHOICES",
    "COLLECTOR_KINDS",
    "check_collector",
    "make_collector",
    "resolve_collector",
]

#: the kinds of collector
COLLECTOR_KINDS = ("local", "multi", "ray")
#: the values of ``kind`` and of the examples' ``--collector``: ``auto`` is ``local`` for one
#: worker and ``multi`` for more (what ``--num-workers`` alone meant before ``--collector``)
COLLECTOR_CHOICES = ("auto", *COLLECTOR_KINDS)


def resolve_collector(kind: str, num_workers: int) -> str:
    """The collector kind that ``kind`` means for ``num_workers`` workers.

    Examples:
        >>> resolve_collector("auto", 1), resolve_collector("auto", 4), resolve_collector("ray", 1)
        ('local', 'multi', 'ray')
    """
    if kind not in COLLECTOR_CHOICES:
        raise ValueError(
            f"unknown --collector {kind!r}; choose one of {', '.join(COLLECTOR_CHOICES)}"
        )
    if kind == "auto":
        return "local" if num_workers == 1 else "multi"
    return kind


# RayCollector's own arguments; every other keyword goes to the collector on each worker
_RAY_TOP_LEVEL = {
    "init_random_frames",
    "reset_at_each_iter",
    "max_frames_per_traj",
    "exploration_type",
    "postproc",
    "split_trajs",
    "device",
    "storing_device",
    "env_device",
    "policy_device",
}


def check_collector(
    kind: str, num_workers: int, *, address: str | None = None, connect_timeout: float = 10.0
) -> None:
    """Check ``kind`` and ``num_workers`` (and, for ``ray``, that Ray is installed and the
    cluster answers and has a CPU per worker) before anything is written.

    Raises:
        ValueError: an unknown kind, ``num_workers < 1``, or more workers than CPUs.
        ImportError: ``ray`` without Ray installed (naming ``pip install
            torchrl_oc[distributed]``).
        ConnectionError: ``RAY_ADDRESS`` does not answer within ``connect_timeout`` seconds.

    Examples:
        >>> check_collector("multi", 2)
        >>> check_collector("thread", 2)
        Traceback (most recent call last):
        ...
        ValueError: unknown --collector 'thread'; choose one of auto, local, multi, ray
        >>> check_collector("local", 0)
        Traceback (most recent call last):
        ...
        ValueError: --num-workers must be an int >= 1, got 0.
    """
    if isinstance(num_workers, bool) or not isinstance(num_workers, int) or num_workers < 1:
        raise ValueError(f"--num-workers must be an int >= 1, got {num_workers!r}.")
    if resolve_collector(kind, num_workers) == "ray":
        init_ray(num_workers, address=address, connect_timeout=connect_timeout)


def _generators(policy: nn.Module) -> list[str]:
    found = []
    for name, module in policy.named_modules():
        for attr, value in vars(module).items():
            if isinstance(value, torch.Generator):
                found.append(f"{name or type(policy).__name__}.{attr}")
    return found


def make_collector(
    kind: Literal["auto", "local", "multi", "ray"],
    env_fn: Callable[[], EnvBase] | Sequence[Callable[[], EnvBase]],
    policy: nn.Module,
    *,
    frames_per_batch: int,
    total_frames: int,
    num_workers: int = 1,
    versioned: Mapping[nn.Module, Callable[[], int]] | None = None,
    ray_address: str | None = None,
    **kwargs: Any,
):
    """A collector of ``kind`` over ``num_workers`` envs built by ``env_fn``.

    Args:
        kind (str): ``"local"``, ``"multi"`` or ``"ray"`` (see the module docstring), or
            ``"auto"`` (:func:`resolve_collector`: local for one worker, multi for more).
        env_fn (callable or list of callables): a picklable env constructor (e.g.
            ``functools.partial(make_env, "FetchPush")``), or one per worker.
        policy (nn.Module): the learner's policy. ``multi`` and ``ray`` send it to other
            processes, which cannot receive a ``torch.Generator``: build such a policy to draw
            from the global RNG, which :meth:`set_seed` seeds per worker.

    Keyword Args:
        frames_per_batch (int): frames per batch over all workers, a multiple of ``num_workers``.
        total_frames (int): frames in all (-1: forever).
        num_workers (int): envs (``local``) or worker processes / actors. Defaults to 1.
        versioned (mapping nn.Module -> callable, optional): ``ray`` only: sub-modules of
            ``policy`` sent only when their version counter moved (see
            :class:`~torchrl_oc.collectors.ray_collector.VersionedRayCollector`).
        ray_address (str, optional): ``ray`` only: the cluster; defaults to ``RAY_ADDRESS``,
            and without it a local cluster of ``num_workers`` CPUs is started.
        **kwargs: torchrl collector options (``init_random_frames``, ``reset_at_each_iter``,
            ``auto_register_policy_transforms`` ...), passed where each backend takes them.

    Returns:
        a torchrl collector, iterating over TensorDicts of batch ``[num_workers, T]`` (``[T]``
        for one ``local`` env).

    Examples:
        >>> import functools, torch
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl_oc.envs import make_env
        >>> env_fn = functools.partial(make_env, "Slide1D")
        >>> policy = TensorDictModule(torch.nn.Linear(4, 1), ["observation"], ["action"])
        >>> collector = make_collector("local", env_fn, policy, frames_per_batch=20,
        ...                            total_frames=40, num_workers=2,
        ...                            auto_register_policy_transforms=False)
        >>> [batch.shape for batch in collector]
        [torch.Size([2, 10]), torch.Size([2, 10])]
        >>> collector.shutdown()
    """
    check_collector(kind, num_workers, address=ray_address)
    kind = resolve_collector(kind, num_workers)
    if isinstance(env_fn, Sequence):
        env_fns = list(env_fn)
        if len(env_fns) != num_workers:
            raise ValueError(
                f"{len(env_fns)} env constructors for --num-workers {num_workers}: give one "
                "constructor, or one per worker."
            )
    else:
        env_fns = [env_fn] * num_workers
    if not all(callable(f) and not isinstance(f, EnvBase) for f in env_fns):
        raise TypeError(
            "env_fn must be a picklable env constructor (e.g. functools.partial(make_env, "
            "name)), not an env instance: the workers build their own envs."
        )
    if frames_per_batch % num_workers:
        raise ValueError(
            f"frames_per_batch={frames_per_batch} is not a multiple of --num-workers "
            f"{num_workers}: each worker collects the same number of frames."
        )
    if versioned and kind != "ray":
        versioned = None  # local shares the policy object; multi copies all weights in memory
    if kind != "local":
        gens = _generators(policy)
        if gens:
            raise ValueError(
                f"The policy holds torch.Generator objects ({', '.join(gens)}), which cannot be "
                f"sent to --collector {kind} workers: build it with generator=None (it then draws "
                "from the global RNG, which set_seed seeds per worker) or use --collector local."
            )
    if kind == "local":
        env = env_fns[0]() if num_workers == 1 else SerialEnv(num_workers, env_fns)
        return Collector(
            env, policy, frames_per_batch=frames_per_batch, total_frames=total_frames, **kwargs
        )
    if kind == "multi":
        return MultiSyncCollector(
            env_fns,
            policy,
            frames_per_batch=frames_per_batch,
            total_frames=total_frames,
            cat_results="stack",
            **kwargs,
        )
    require_ray()
    from torchrl_oc.collectors.ray_collector import VersionedRayCollector

    top = {k: v for k, v in kwargs.items() if k in _RAY_TOP_LEVEL}
    inner = {k: v for k, v in kwargs.items() if k not in _RAY_TOP_LEVEL}
    return VersionedRayCollector(
        env_fns,
        policy,
        versioned=versioned,
        frames_per_batch=frames_per_batch,
        # RayCollector stops at once on torchrl's "forever" (-1)
        total_frames=sys.maxsize if total_frames < 0 else total_frames,
        sync=True,
        collector_kwargs=inner,
        **top,
    )
