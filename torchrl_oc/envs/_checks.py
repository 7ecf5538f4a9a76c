"""Checks shared by the envs: finite actions on the hot path, argument validation at construction.

:func:`check_finite_action` is the one place where every torchrl_oc env rejects a NaN or inf
action before it reaches the simulator (MuJoCo silently resets its physics state on a NaN
control; a pure-torch env carries the NaN on forever). It costs one sum per step
(``benchmarks/action_check_overhead.py`` measures it inside each env); the detailed message is
only built on failure.

The ``check_*`` argument validators raise a :class:`ValueError` that names the argument, what it
must be and what was given.

Examples:
    >>> import torch
    >>> from torchrl_oc.envs._checks import check_finite_action, check_image_size
    >>> check_finite_action(torch.zeros(2), "action")  # silent
    >>> check_finite_action(torch.tensor([0.0, float("nan")]), "action")
    Traceback (most recent call last):
    ...
    ValueError: Non-finite action in 'action': 1 of 2 entries are NaN or inf ([1]=nan); ...
    >>> check_image_size("image_size", 64)
    (64, 64)
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence

import torch
from tensordict.utils import NestedKey

#: how many bad entries a non-finite-action message lists
_MAX_LISTED = 8
#: actions with at most this many entries are checked in Python, larger ones with torch
_SMALL_ACTION = 64


def check_finite_action(action: torch.Tensor, key: NestedKey) -> None:
    """Raise if ``action`` has a NaN or inf entry, naming ``key`` and the bad entries.

    Call it before the action touches any state: the env is then unchanged and stays usable.

    Args:
        action: the action tensor (any shape; integer and bool tensors always pass).
        key: the action's key in the tensordict (for the message).

    Raises:
        ValueError: listing the index and value of the first bad entries.
    """
    # A NaN or inf entry makes the sum non-finite; a sum of finite entries that overflows to
    # inf is sorted out by the exact elementwise test. Small actions (one env's) are summed
    # in Python: a torch reduction costs far more inside a MuJoCo step than when timed alone
    # (its code is cold there), see benchmarks/action_check_overhead.py.
    if action.numel() <= _SMALL_ACTION:
        values = action.tolist() if action.dim() == 1 else action.reshape(-1).tolist()
        finite = math.isfinite(sum(values))
    else:
        finite = math.isfinite(action.sum().item())
    if not finite and not torch.isfinite(action).all():
        raise ValueError(_non_finite_message(action, key))


def _non_finite_message(action: torch.Tensor, key: NestedKey) -> str:
    action = action.detach().cpu()
    bad = (~torch.isfinite(action)).nonzero().tolist()
    values = action[~torch.isfinite(action)].tolist()
    listed = ", ".join(
        f"[{', '.join(str(i) for i in index)}]={value}"
        for index, value in zip(bad[:_MAX_LISTED], values[:_MAX_LISTED])
    )
    if len(bad) > _MAX_LISTED:
        listed += ", ..."
    return (
        f"Non-finite action in {key!r}: {len(bad)} of {action.numel()} entries are NaN or inf "
        f"({listed}); the step was not taken and the env state is unchanged. Check the policy's "
        "outputs (e.g. clamp or nan_to_num them) and step again."
    )


def check_int(name: str, value, *, minimum: int | None = None) -> int:
    """``value`` as an ``int`` (Python or numpy integer, not bool), optionally ``>= minimum``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name} must be an int, got {value!r} ({type(value).__name__}).")
    if minimum is not None and value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value!r}.")
    return int(value)


def check_number(
    name: str,
    value,
    *,
    positive: bool = False,
    non_negative: bool = False,
    unit: str = "",
) -> float:
    """``value`` as a finite ``float`` (a real number, not bool or str), with an optional sign."""
    unit = f" {unit}" if unit else ""
    if (
        isinstance(value, bool)
        or not isinstance(value, numbers.Real)
        or not math.isfinite(float(value))
    ):
        raise ValueError(f"{name} must be a finite number{unit}, got {value!r}.")
    value = float(value)
    if positive and value <= 0:
        raise ValueError(f"{name} must be > 0{unit}, got {value!r}.")
    if non_negative and value < 0:
        raise ValueError(f"{name} must be >= 0{unit}, got {value!r}.")
    return value


def check_image_size(name: str, value) -> tuple[int, int]:
    """An image size given as one int (square) or ``(height, width)`` ints, each >= 1."""
    if isinstance(value, numbers.Integral) and not isinstance(value, bool):
        value = (value, value)
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence) or len(value) != 2:
        raise ValueError(
            f"{name} must be an int or a pair (height, width) of ints >= 1, got {value!r}."
        )
    height, width = value
    for side, which in ((height, "height"), (width, "width")):
        if isinstance(side, bool) or not isinstance(side, numbers.Integral) or side < 1:
            raise ValueError(
                f"{name} must be an int or a pair (height, width) of ints >= 1; its {which} is "
                f"{side!r} (in {value!r})."
            )
    return int(height), int(width)
