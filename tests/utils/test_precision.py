"""utils.precision: bf16 only where the host runs it natively; the warning for an explicit bf16."""

from __future__ import annotations

import warnings

import pytest
import torch

from torchrl_oc.utils import precision
from torchrl_oc.utils.precision import (
    PRECISIONS,
    autocast_dtype,
    bf16_supported,
    check_precision,
    resolve_precision,
)


@pytest.fixture
def native_bf16(monkeypatch):
    """Set what torch's oneDNN capability query answers (torch is patched, not our code)."""

    def _set(value: bool):
        monkeypatch.setattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: value)
        monkeypatch.setattr(precision, "_WARNED", set())

    return _set


def test_auto_follows_the_host(native_bf16):
    native_bf16(True)
    assert bf16_supported() and autocast_dtype() is torch.bfloat16
    assert resolve_precision("auto") is torch.bfloat16
    native_bf16(False)
    assert not bf16_supported() and autocast_dtype() is None
    assert resolve_precision("auto") is None


def test_fp32_is_never_autocast(native_bf16):
    for value in (True, False):
        native_bf16(value)
        assert resolve_precision("fp32") is None


def test_explicit_bf16_warns_once_where_emulated(native_bf16):
    native_bf16(False)
    with pytest.warns(RuntimeWarning, match=r"16x slower.*--cai-precision auto"):
        assert resolve_precision("bf16", option="cai_precision") is torch.bfloat16
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert resolve_precision("bf16", option="cai_precision") is torch.bfloat16  # once


def test_explicit_bf16_is_silent_where_native(native_bf16):
    native_bf16(True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert resolve_precision("bf16") is torch.bfloat16


def test_cuda_and_other_devices(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda *a, **k: True)
    assert autocast_dtype("cuda") is torch.bfloat16
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda *a, **k: False)
    assert autocast_dtype("cuda:0") is None
    assert autocast_dtype("meta") is None


def test_bad_choice_names_the_choices():
    assert PRECISIONS == ("auto", "bf16", "fp32")
    with pytest.raises(ValueError, match=r"--slot-precision must be one of auto, bf16, fp32"):
        check_precision("fp16", "slot_precision")
    with pytest.raises(ValueError, match="got 'half'"):
        resolve_precision("half")
