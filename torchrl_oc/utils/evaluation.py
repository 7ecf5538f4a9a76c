"""Deterministic evaluation of a goal-conditioned policy on a goal env."""

from __future__ import annotations

import torch
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.envs import EnvBase, ExplorationType, set_exploration_type

__all__ = ["evaluate_goal_policy"]


@torch.no_grad()
def evaluate_goal_policy(
    env: EnvBase,
    policy: TensorDictModuleBase,
    num_episodes: int,
    *,
    max_steps: int = 50,
    scorer: TensorDictModuleBase | None = None,
    achieved_goal_key: NestedKey = "achieved_goal",
    success_key: NestedKey = ("next", "is_success"),
    move_threshold: float = 0.05,
) -> dict[str, float]:
    """Run ``num_episodes`` deterministic episodes and report success and object motion.

    The evaluation of the CAI paper (Seitzer, Schölkopf & Martius 2021,
    https://arxiv.org/abs/2106.03443): success is the ``is_success`` flag of the final step; an
    episode *moved* the object if its final position is more than ``move_threshold`` from the
    initial one, and *lifted* it if it rose more than ``move_threshold`` above its initial height
    at some step (the object is the achieved goal of the Fetch object tasks). With a ``scorer``
    (e.g. :class:`~torchrl_oc.cai.scorer.CAIScorer`) the mean CAI score of the visited states is
    reported too.

    The env may be batched (e.g. a :class:`~torchrl.envs.ParallelEnv`): each rollout runs one
    episode per env until ``num_episodes`` have been run (the last rollouts may run a few more).

    Args:
        env (EnvBase): the goal env.
        policy (TensorDictModuleBase): run under ``ExplorationType.DETERMINISTIC``.
        num_episodes (int): at least 1.

    Keyword Args:
        max_steps (int): episode length. Defaults to 50 (Fetch).
        scorer (TensorDictModuleBase, optional): writes ``scorer.out_key`` for each state.
        achieved_goal_key (NestedKey): the object position. Defaults to ``"achieved_goal"``.
        success_key (NestedKey): defaults to ``("next", "is_success")``.
        move_threshold (float): metres. Defaults to 0.05.

    Returns:
        dict: ``success_rate``, ``object_moved``, ``object_lifted``, ``mean_cai`` (NaN without a
        scorer) and ``eval_episodes``.

    Examples:
        >>> from torchrl_oc.envs import make_env
        >>> env = make_env("FetchPush")
        >>> policy = lambda td: td.set("action", env.action_spec.zero())  # does nothing
        >>> stats = evaluate_goal_policy(env, policy, 2, max_steps=5)
        >>> stats["eval_episodes"], stats["object_moved"], stats["object_lifted"]
        (2, 0.0, 0.0)
        >>> env.close()
    """
    if isinstance(num_episodes, bool) or not isinstance(num_episodes, int) or num_episodes < 1:
        raise ValueError(f"num_episodes must be a positive int, got {num_episodes!r}.")
    success, moved, lifted, cai = [], [], [], []
    done_episodes = 0
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        while done_episodes < num_episodes:
            td = env.rollout(max_steps, policy, break_when_any_done=False)  # [*B, T]
            ag = td.get(("next", achieved_goal_key))
            start = td.get(achieved_goal_key)[..., :1, :]
            success.append(td.get(success_key)[..., -1, :].float().reshape(-1))
            moved.append(
                (torch.linalg.vector_norm(ag[..., -1, :] - start[..., 0, :], dim=-1))
                .gt(move_threshold)
                .float()
                .reshape(-1)
            )
            rise = (ag[..., 2] - start[..., 2]).amax(-1)
            lifted.append(rise.gt(move_threshold).float().reshape(-1))
            if scorer is not None:
                cai.append(scorer(td.reshape(-1)).get(scorer.out_key).float().reshape(-1))
            done_episodes += success[-1].numel()
    return {
        "eval_episodes": done_episodes,
        "success_rate": float(torch.cat(success).mean()),
        "object_moved": float(torch.cat(moved).mean()),
        "object_lifted": float(torch.cat(lifted).mean()),
        "mean_cai": float(torch.cat(cai).mean()) if cai else float("nan"),
    }
