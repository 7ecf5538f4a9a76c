"""torchrl_oc.smorl.update_profiling: the buffer fill and the loss comparison of the update
benchmarks, on a small agent."""

import json

import torch

from torchrl_oc.smorl import (
    SMORLAgent,
    compare_loss_gradients,
    fill_replay_buffer,
    ms_per_call,
    parse_config,
    pretrain_data,
    write_update_results,
)

SMALL = [
    "--n-objects", "1", "--pretrain-steps", "100", "--batch-size", "16", "--horizon", "10",
    "--num-cells", "32", "--head-dim", "4", "--no-progress",
]  # fmt: skip


def test_fill_then_compare_loss_gradients(tmp_path):
    torch.set_num_threads(1)
    cfg = parse_config(SMALL)
    agent = SMORLAgent(cfg, pretrain_data(cfg))
    fill_replay_buffer(agent, cfg, 40)
    assert len(agent.rb) == 40
    same = compare_loss_gradients((agent, agent.loss_terms), (agent, agent.loss_terms), 2)
    assert same["max_abs_diff_grad"] == 0.0 and same["max_rel_diff_loss_terms"] == 0.0
    # another agent with other parameters on the same batches: the comparison sees it
    other = SMORLAgent(parse_config([*SMALL, "--seed", "1"]), pretrain_data(cfg))
    differ = compare_loss_gradients((agent, agent.loss_terms), (other, other.loss_terms), 1)
    assert differ["max_rel_diff_grad_norm"] > 1e-3
    assert ms_per_call(lambda: agent.update(1), repeats=2) > 0
    write_update_results(tmp_path / "out.json", "x.py", 1, [same], note="test")
    saved = json.loads((tmp_path / "out.json").read_text())
    assert saved["results"] == [same] and "cpu_capability" in saved["host"]
