"""utils.host: the host record that every results JSON carries."""

from __future__ import annotations

import json

import torch

from torchrl_oc.utils.host import host_info, host_summary


def test_host_info_records_what_timings_depend_on(monkeypatch):
    monkeypatch.setattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: False)
    info = host_info()
    json.dumps(info)  # a JSON value
    assert info["cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    assert info["bf16_supported"] is False
    assert info["torch_threads"] == torch.get_num_threads()
    assert isinstance(info["cpu_model"], str) and info["cpu_model"]
    summary = host_summary(info)
    assert info["cpu_model"] in summary and "no bf16" in summary


def test_host_summary_of_an_old_record():
    assert host_summary({}) == "host not recorded"
    one = {"cpu_model": "X", "cpu_capability": "AVX512", "bf16_supported": True}
    assert host_summary({**one, "torch_threads": 1}) == "X, AVX512, bf16, 1 thread"
