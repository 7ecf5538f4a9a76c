"""Ray, imported lazily: the install hint, the cluster connection and its size check.

Ray is an optional dependency (``pip install torchrl_oc[distributed]``): nothing here imports it
before :func:`require_ray` is called. :func:`init_ray` connects to the cluster named by
``RAY_ADDRESS`` (or ``address=``) when one is given, after checking within ``connect_timeout``
seconds that its head answers, and otherwise starts a local cluster with one CPU per worker and
no dashboard (``ray.init(num_cpus=num_workers, include_dashboard=False)``) whose workers run at
the caller's priority (Ray's default niceness 15 starves them on a busy host). Either way it
checks that the cluster has a CPU for every worker.

Examples:
    >>> from torchrl_oc.collectors.cluster import parse_address
    >>> parse_address("10.0.0.5:6379"), parse_address("ray://head.example:10001")
    (('10.0.0.5', 6379), ('head.example', 10001))
    >>> parse_address("auto") is None
    True
"""

from __future__ import annotations

import os
import socket
import time
from types import ModuleType

from torchrl._utils import logger as torchrl_logger

__all__ = ["RAY_INSTALL_HINT", "cluster_cpus", "init_ray", "parse_address", "require_ray"]

#: what to install for the ``ray`` collector and the sweeps
RAY_INSTALL_HINT = "pip install torchrl_oc[distributed]"


def require_ray() -> ModuleType:
    """Import and return ``ray``, or raise an ``ImportError`` naming the extra to install."""
    try:
        import ray
    except ImportError as err:
        raise ImportError(
            f"The ray collector and seed sweeps need Ray, which is not installed: run "
            f"`{RAY_INSTALL_HINT}` (Ray >= 2.60 with Tune), or use --collector local or multi."
        ) from err
    return ray


def parse_address(address: str) -> tuple[str, int] | None:
    """``(host, port)`` of a Ray address (``host:port``, ``ray://host:port``); None for
    ``auto`` / ``local``, which Ray resolves itself."""
    address = address.strip()
    if address in ("auto", "local"):
        return None
    for scheme in ("ray://", "http://", "https://"):
        if address.startswith(scheme):
            address = address[len(scheme) :]
    host, sep, port = address.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise ValueError(
            f"RAY_ADDRESS={address!r} is not a Ray address: give host:port of the head node "
            "(the address `ray start --head` prints), ray://host:port, or auto."
        )
    return host, int(port)


def _check_reachable(address: str, timeout: float) -> None:
    target = parse_address(address)
    if target is None:
        return
    start = time.monotonic()
    try:
        with socket.create_connection(target, timeout=timeout):
            pass
    except OSError as err:
        raise ConnectionError(
            f"No Ray cluster answers at RAY_ADDRESS={address!r} ({err}; checked for "
            f"{time.monotonic() - start:.1f} s). Start its head with `ray start --head`, fix "
            "RAY_ADDRESS, or unset it to start a local cluster."
        ) from err


def cluster_cpus() -> int:
    """CPUs of the connected Ray cluster (all nodes)."""
    ray = require_ray()
    return int(ray.cluster_resources().get("CPU", 0))


def init_ray(
    num_workers: int, *, address: str | None = None, connect_timeout: float = 10.0
) -> ModuleType:
    """Connect to (or start) a Ray cluster with a CPU for each of ``num_workers`` workers.

    Args:
        num_workers (int): collector workers (Ray actors of one CPU each), >= 1.

    Keyword Args:
        address (str, optional): the cluster; defaults to the ``RAY_ADDRESS`` environment
            variable, and without it a local cluster of ``num_workers`` CPUs is started.
        connect_timeout (float): seconds to wait for the head node to answer. Defaults to 10.

    Returns:
        the ``ray`` module, initialised.

    Raises:
        ImportError: Ray is not installed (the message names ``pip install
            torchrl_oc[distributed]``).
        ConnectionError: the address does not answer.
        ValueError: ``num_workers < 1``, or more workers than the cluster has CPUs.
    """
    if isinstance(num_workers, bool) or not isinstance(num_workers, int) or num_workers < 1:
        raise ValueError(f"--num-workers must be an int >= 1, got {num_workers!r}.")
    ray = require_ray()
    if address is None:
        address = os.environ.get("RAY_ADDRESS") or None
    if address:
        _check_reachable(address, connect_timeout)
    if not ray.is_initialized():
        if address:
            try:
                ray.init(address=address, logging_level="warning")
            except (ConnectionError, RuntimeError, TimeoutError) as err:
                raise ConnectionError(
                    f"Could not join the Ray cluster at RAY_ADDRESS={address!r}: {err}. Start "
                    "its head with `ray start --head`, or unset RAY_ADDRESS for a local cluster."
                ) from err
        else:
            if num_workers > (os.cpu_count() or 1):
                torchrl_logger.warning(
                    f"Starting a local Ray cluster of {num_workers} CPUs on a machine with "
                    f"{os.cpu_count()}: the workers will share cores."
                )
            # Ray runs its workers at niceness 15; collectors are the run's main work, so they
            # keep the learner's priority (on a busy host niced workers barely run)
            os.environ.setdefault("RAY_worker_niceness", "0")
            ray.init(num_cpus=num_workers, include_dashboard=False, logging_level="warning")
    cpus = cluster_cpus()
    if num_workers > cpus:
        raise ValueError(
            f"--num-workers {num_workers} needs {num_workers} CPUs, but the Ray cluster has "
            f"{cpus}: use --num-workers <= {cpus}, or add nodes (`ray start --address ...`)."
        )
    return ray
