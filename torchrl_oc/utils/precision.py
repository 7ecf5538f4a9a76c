"""Pick the autocast precision from what the host supports.

bf16 autocast is a large speed-up where the hardware has native bf16 (Intel AMX / AVX512-BF16,
recent CUDA GPUs) and a large slow-down where torch emulates it: on an AVX2-only AMD EPYC a CAI
model update at batch 500 ran 16x slower under bf16 than in fp32, and ``CAIScorer`` 6x slower
(``benchmarks/results/cai_model_update.json``, ``benchmarks/results/cai_scoring_speed.json``).
So every option that can turn bf16 on takes ``auto`` / ``bf16`` / ``fp32``:

* ``auto`` (the default everywhere): bf16 where :func:`bf16_supported` says so, else fp32;
* ``bf16``: bf16 even where it is emulated (with a one-time warning);
* ``fp32``: no autocast.

Example:
    >>> import torch
    >>> from torchrl_oc.utils.precision import autocast_dtype, resolve_precision
    >>> autocast_dtype() in (torch.bfloat16, None)
    True
    >>> resolve_precision("fp32") is None
    True
    >>> dtype = resolve_precision("auto")
    >>> with torch.autocast("cpu", dtype=dtype or torch.bfloat16, enabled=dtype is not None):
    ...     y = torch.nn.Linear(4, 2)(torch.randn(3, 4))
"""

from __future__ import annotations

import warnings

import torch

__all__ = [
    "PRECISIONS",
    "autocast_dtype",
    "bf16_supported",
    "check_precision",
    "resolve_precision",
]

PRECISIONS = ("auto", "bf16", "fp32")
"""The values every precision option accepts."""

# what an emulated bf16 cost on an AVX2-only host, from the committed benchmark files
_SLOWDOWN_NOTE = (
    "on an AVX2-only AMD EPYC a CAI model update ran 16x slower under bf16 autocast than in fp32, "
    "and CAIScorer 6x slower (benchmarks/results/cai_model_update.json, cai_scoring_speed.json)"
)
_WARNED: set[str] = set()


def _device_type(device: str | torch.device) -> str:
    return torch.device(device).type


def bf16_supported(device: str | torch.device = "cpu") -> bool:
    """Whether ``device`` runs bf16 natively rather than by emulation.

    On CPU this is oneDNN's own test (``torch.ops.mkldnn._is_mkldnn_bf16_supported()``: AVX512
    with BF16/AMX on x86, or BF16 on Arm); on CUDA it is ``torch.cuda.is_bf16_supported()``.
    Any other device type gives False.
    """
    kind = _device_type(device)
    if kind == "cpu":
        try:
            return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
        except (AttributeError, RuntimeError):  # torch built without oneDNN
            return False
    if kind == "cuda":
        return torch.cuda.is_available() and bool(torch.cuda.is_bf16_supported())
    return False


def autocast_dtype(device: str | torch.device = "cpu") -> torch.dtype | None:
    """``torch.bfloat16`` where ``device`` supports bf16 natively, else ``None`` (fp32)."""
    return torch.bfloat16 if bf16_supported(device) else None


def check_precision(choice: str, option: str = "precision") -> str:
    """Return ``choice`` if it is one of :data:`PRECISIONS`, else raise a ``ValueError``."""
    if choice not in PRECISIONS:
        raise ValueError(
            f"--{option.replace('_', '-')} must be one of {', '.join(PRECISIONS)}, got {choice!r}"
        )
    return choice


def resolve_precision(
    choice: str, device: str | torch.device = "cpu", option: str = "precision"
) -> torch.dtype | None:
    """The autocast dtype for an ``auto`` / ``bf16`` / ``fp32`` option (``None`` means fp32).

    ``bf16`` on a device without native bf16 is honoured, with a warning (once per option) that
    names the measured slowdown and the fix.
    """
    check_precision(choice, option)
    if choice == "fp32":
        return None
    if choice == "auto":
        return autocast_dtype(device)
    if not bf16_supported(device) and option not in _WARNED:
        _WARNED.add(option)
        capability = (
            torch.backends.cpu.get_cpu_capability() if _device_type(device) == "cpu" else device
        )
        warnings.warn(
            f"--{option.replace('_', '-')} bf16 on a {_device_type(device)} without native bf16 "
            f"(capability {capability}): bf16 is emulated there and slow; {_SLOWDOWN_NOTE}. "
            f"Use --{option.replace('_', '-')} auto (or fp32) on this host.",
            RuntimeWarning,
            stacklevel=2,
        )
    return torch.bfloat16
