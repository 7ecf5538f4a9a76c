"""torchrl_oc.collectors: the same env factories and policy collected locally, in worker
processes or on a Ray cluster (:func:`make_collector`).

Ray is optional (``pip install torchrl_oc[distributed]``) and imported only for ``kind="ray"``.
"""

from torchrl_oc.collectors.cluster import RAY_INSTALL_HINT, cluster_cpus, init_ray, require_ray
from torchrl_oc.collectors.factory import (
    COLLECTOR_CHOICES,
    COLLECTOR_KINDS,
    check_collector,
    make_collector,
    resolve_collector,
)
from torchrl_oc.collectors.worker import WorkerCollector, policy_digest

__all__ = [
    "COLLECTOR_CHOICES",
    "COLLECTOR_KINDS",
    "RAY_INSTALL_HINT",
    "WorkerCollector",
    "check_collector",
    "cluster_cpus",
    "init_ray",
    "make_collector",
    "policy_digest",
    "require_ray",
    "resolve_collector",
]
