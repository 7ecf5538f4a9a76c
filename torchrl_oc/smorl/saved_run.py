"""A finished or running SMORL run, loaded back from its folder for evaluation.

``examples/smorl.py`` writes ``config.json`` (every flag) and ``checkpoint/state.pt`` into its
``--logdir``. :func:`load_run_config` rebuilds the run's :class:`~torchrl_oc.smorl.SMORLConfig`
from the first; :func:`load_run_agent` builds the run's :class:`~torchrl_oc.smorl.SMORLAgent`
and loads the checkpoint's networks, so a trained policy can be evaluated with other settings
(other numbers of objects, the authors' composition protocol; see
``benchmarks/smorl_eval_ood.py`` and ``benchmarks/smorl_eval_trace.py``).

Example::

    cfg, agent, state = load_run_agent(Path("runs/smorl/gt_attention_3obj/seed0"))
    evaluator = SMORLEvaluator(dataclasses.replace(cfg, eval_protocol="authors"), agent)
    print(evaluator(int(state["run"]["env_steps"])))
"""

from __future__ import annotations

import json
from pathlib import Path

import torch

from torchrl_oc.smorl.agent import SMORLAgent
from torchrl_oc.smorl.builders import pretrain_data
from torchrl_oc.smorl.config import SMORLConfig, parse_config
from torchrl_oc.utils.run_dir import saved_config_argv

__all__ = ["load_run_agent", "load_run_config"]


def load_run_config(run_dir: Path) -> SMORLConfig:
    """The :class:`SMORLConfig` a run was started with, from ``run_dir/config.json``.

    Flags added after the run started take the value that reproduces it: ``rim_clamp`` False
    (the env it trained on) and ``precision`` from the former ``bf16`` flag.
    """
    path = Path(run_dir) / "config.json"
    if not path.exists():
        raise FileNotFoundError(
            f"{path} does not exist: pass the --logdir of an examples/smorl.py run."
        )
    saved = json.loads(path.read_text())
    saved.setdefault("rim_clamp", "False")
    saved.setdefault("precision", "bf16" if saved.get("bf16") == "True" else "fp32")
    return parse_config(saved_config_argv(SMORLConfig, saved))


def load_run_agent(
    run_dir: Path, *, policy: str | None = "attention"
) -> tuple[SMORLConfig, SMORLAgent, dict]:
    """The run's config, its agent with the checkpoint's networks, and the checkpoint.

    Args:
        run_dir: the run's ``--logdir``.
        policy: the policy the caller needs (``"attention"`` for evaluation by composition);
            ``None`` accepts any.
    """
    run_dir = Path(run_dir)
    cfg = load_run_config(run_dir)
    if policy is not None and cfg.policy != policy:
        raise ValueError(
            f"{run_dir} trained a {cfg.policy!r} policy; this evaluation needs {policy!r}."
        )
    path = run_dir / "checkpoint" / "state.pt"
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist: the run has not checkpointed yet.")
    state = torch.load(path, weights_only=False)
    agent = SMORLAgent(cfg, pretrain_data(cfg))
    agent.loss.load_state_dict(state["agent"]["loss"])
    return cfg, agent, state
