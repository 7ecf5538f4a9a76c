"""What machine a measurement ran on: recorded in every results JSON.

Example:
    >>> from torchrl_oc.utils.host import host_info
    >>> sorted(host_info())  # doctest: +NORMALIZE_WHITESPACE
    ['bf16_supported', 'cpu_capability', 'cpu_model', 'load_1min', 'logical_cpus', 'machine',
     'python', 'torch', 'torch_threads']
"""

from __future__ import annotations

import os
import platform

import torch

from torchrl_oc.utils.precision import bf16_supported

__all__ = ["cpu_model", "host_info", "host_summary"]


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), or ``platform.processor()`` elsewhere."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def host_info() -> dict:
    """CPU model, torch's CPU capability, native bf16 support, threads and the 1-minute load."""
    try:
        load = round(os.getloadavg()[0], 2)
    except OSError:
        load = None
    return {
        "cpu_model": cpu_model(),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "bf16_supported": bf16_supported("cpu"),
        "torch_threads": torch.get_num_threads(),
        "logical_cpus": os.cpu_count(),
        "load_1min": load,
        "machine": platform.machine(),
        "python": platform.python_version(),
        "torch": torch.__version__,
    }


def host_summary(info: dict) -> str:
    """One line for docs: ``"AMD EPYC, AVX2, no bf16, 1 thread, load 1.9"``."""
    if not info:
        return "host not recorded"
    bf16 = "bf16" if info.get("bf16_supported") else "no bf16"
    threads = info.get("torch_threads")
    parts = [str(info.get("cpu_model", "?")), str(info.get("cpu_capability", "?")), bf16]
    if threads is not None:
        parts.append(f"{threads} thread{'s' if threads != 1 else ''}")
    if info.get("load_1min") is not None:
        parts.append(f"load {info['load_1min']}")
    return ", ".join(parts)
