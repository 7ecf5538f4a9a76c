"""Cost and numerics of SMORL's SAC update: what the ``benchmarks/smorl_update_*.py`` scripts share.

SMORL runs on CPU are bounded by SAC updates, not by env steps. These helpers fill a
:class:`~torchrl_oc.smorl.SMORLAgent`'s replay buffer with real ``MultiObjectRearrange``
transitions (:func:`fill_replay_buffer`), time a call (:func:`ms_per_call`), and compare two
loss forwards of the same parameters on the same batches (:func:`compare_loss_gradients`:
eager against ``torch.compile``, fp32 against bf16 autocast), so that a faster update is only
taken once its loss terms and gradients are shown to match.

Example::

    cfg = parse_config(["--n-objects", "1", "--pretrain-steps", "100", "--batch-size", "16"])
    agent = SMORLAgent(cfg, pretrain_data(cfg))
    fill_replay_buffer(agent, cfg, 200)
    print(ms_per_call(lambda: agent.update(1), repeats=5))
    print(compare_loss_gradients((agent, agent.loss_terms), (agent, agent.loss_terms), 1))
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch

from torchrl_oc.smorl.agent import SMORLAgent
from torchrl_oc.smorl.builders import train_env_factory
from torchrl_oc.smorl.config import SMORLConfig, episode_steps
from torchrl_oc.utils.host import host_info

__all__ = [
    "compare_loss_gradients",
    "fill_replay_buffer",
    "loss_gradients",
    "ms_per_call",
    "write_update_results",
]

LossFn = Callable[[object], tuple[torch.Tensor, torch.Tensor]]


def fill_replay_buffer(agent: SMORLAgent, cfg: SMORLConfig, steps: int) -> None:
    """Extend ``agent.rb`` with about ``steps`` transitions of the run's training env (the
    agent's actor acting; imagined goals and the matching reward for attention policies)."""
    env = train_env_factory(cfg, agent)()
    env.set_seed(cfg.seed)
    n = episode_steps(cfg)
    with torch.no_grad():
        for _ in range(max(1, steps // n)):
            agent.rb.extend(env.rollout(n, agent.actor))
    env.close()


def ms_per_call(fn: Callable[[], object], repeats: int) -> float:
    """Mean wall-clock milliseconds of ``fn()`` over ``repeats`` calls."""
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - t0) / repeats * 1e3


def loss_gradients(
    agent: SMORLAgent, fn: LossFn, batch, seed: int
) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """Loss terms and parameter gradients of ``fn(batch)`` (``agent.loss``'s parameters), the
    actor's sampled actions seeded with ``seed``; the gradients are cleared again after."""
    agent.optimizer.zero_grad(set_to_none=True)
    torch.manual_seed(seed)
    loss, terms = fn(batch)
    loss.backward()
    out = [p.grad.clone() for p in agent.loss.parameters() if p.grad is not None]
    agent.optimizer.zero_grad(set_to_none=True)
    return terms, out


def compare_loss_gradients(
    reference: tuple[SMORLAgent, LossFn], other: tuple[SMORLAgent, LossFn], checks: int
) -> dict:
    """``other`` against ``reference`` on ``checks`` batches of the reference's buffer.

    Each is an ``(agent, loss_fn)`` pair (the same agent twice for eager against compiled).
    Returns the largest relative difference of a loss term, the largest absolute difference of
    a gradient entry and the largest norm of the gradient difference over the reference
    gradient's norm.
    """
    worst_abs, worst_rel, worst_term = 0.0, 0.0, 0.0
    for i in range(checks):
        batch = reference[0].rb.sample()
        t_e, g_e = loss_gradients(*reference, batch, seed=i)
        t_c, g_c = loss_gradients(*other, batch, seed=i)
        worst_term = max(worst_term, ((t_e - t_c).abs() / t_e.abs().clamp_min(1e-6)).max().item())
        flat_e = torch.cat([g.flatten() for g in g_e])
        flat_c = torch.cat([g.flatten() for g in g_c])
        worst_abs = max(worst_abs, (flat_e - flat_c).abs().max().item())
        worst_rel = max(worst_rel, ((flat_e - flat_c).norm() / flat_e.norm()).item())
    return {
        "checks": checks,
        "max_rel_diff_loss_terms": worst_term,
        "max_abs_diff_grad": worst_abs,
        "max_rel_diff_grad_norm": worst_rel,
    }


def write_update_results(path: Path, script: str, n_objects: int, results: list, note: str):
    """Write a benchmark's rows as JSON with its command line, the host and ``note``."""
    out = {
        "command": f"python benchmarks/{script} " + " ".join(sys.argv[1:]),
        "host": host_info(),
        "machine": {"cpu_count": os.cpu_count(), "threads": 1, "python": platform.python_version()},
        "torch": torch.__version__,
        "n_objects": n_objects,
        "note": note,
        "results": results,
    }
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=1) + "\n")
