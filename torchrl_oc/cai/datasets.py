"""Evaluation data for causal influence detection: labelled transitions as TensorDicts.

The CAI detection study (thesis ch. 5; https://arxiv.org/abs/2106.03443, Sec. 5) trains a
transition model on one set of episodes and scores held-out transitions against ground-truth
control labels ``("next", "control")``. This module collects such episodes with TorchRL
rollouts and splits them by episode:

- :func:`collect_episodes`: ``num_episodes`` rollouts of any env and policy, stacked ``[E, T]``.
- :func:`make_fetch_detection_data`: a Fetch task (default ``FetchPickAndPlace``) with
  counterfactual control labels; random-policy episodes plus episodes of the noisy scripted
  :class:`~torchrl_oc.cai.scripted_policies.FetchPickAndPlacePolicy` (random actions alone
  almost never touch the block).
- :func:`make_slide1d_detection_data`: the batched Slide1D env with a random policy.
- :func:`split_episodes`: a seeded random train / held-out split along the episode dimension.

Examples:
    >>> from torchrl_oc.cai.datasets import make_slide1d_detection_data, split_episodes
    >>> data = make_slide1d_detection_data(num_episodes=8, batch_size=4, seed=0)
    >>> data.batch_size[0]
    8
    >>> train, test = split_episodes(data, held_out_fraction=0.25, seed=0)
    >>> train.batch_size[0], test.batch_size[0]
    (6, 2)
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase
from tqdm.auto import tqdm

from torchrl_oc.cai.scripted_policies import FetchPickAndPlacePolicy
from torchrl_oc.envs import make_env

__all__ = [
    "collect_episodes",
    "make_fetch_detection_data",
    "make_slide1d_detection_data",
    "split_episodes",
]


def collect_episodes(
    env: EnvBase,
    policy: Callable[[TensorDictBase], TensorDictBase] | None = None,
    *,
    num_episodes: int,
    max_steps: int,
    progress: bool = False,
    desc: str | None = None,
) -> TensorDictBase:
    """Roll out ``num_episodes`` episodes of ``env`` and stack them ``[num_episodes, T]``.

    Each call to ``env.rollout(max_steps, policy)`` yields ``prod(env.batch_size)`` episodes
    (a batched env runs several at once); rollouts are repeated until enough are collected.

    Args:
        env: a TorchRL env (any batch size); its episodes must all last the same number of
            steps (truncated at ``max_steps`` or by the env's own time limit).
        policy: a TensorDictModule or callable writing ``"action"``; ``None`` = uniform random
            actions from the env's action spec.
        num_episodes: episodes to return.
        max_steps: rollout length.
        progress: show a tqdm progress bar (episodes).
        desc: progress-bar label.

    Returns:
        a TensorDict of batch size ``[num_episodes, T]``.

    Raises:
        ValueError: if ``num_episodes`` < 1 or episodes of different lengths come back.
    """
    if num_episodes < 1:
        raise ValueError(f"num_episodes must be >= 1, got {num_episodes}.")
    chunks = []
    collected = 0
    with tqdm(total=num_episodes, disable=not progress, desc=desc, unit="ep") as bar:
        while collected < num_episodes:
            with torch.no_grad():
                td = env.rollout(max_steps, policy, break_when_any_done=True)
            td = td.reshape(-1, td.shape[-1])
            if chunks and td.shape[-1] != chunks[0].shape[-1]:
                raise ValueError(
                    f"Episodes of different lengths ({chunks[0].shape[-1]} and {td.shape[-1]} "
                    "steps); use an env with a fixed episode length and set max_steps to it."
                )
            chunks.append(td)
            collected += td.shape[0]
            bar.update(min(td.shape[0], num_episodes - bar.n))
    return torch.cat(chunks, 0)[:num_episodes]


def split_episodes(
    data: TensorDictBase, *, held_out_fraction: float = 0.2, seed: int = 0
) -> tuple[TensorDictBase, TensorDictBase]:
    """Randomly split episodes (dim 0) into a training and a held-out part.

    Args:
        data: a TensorDict ``[E, ...]`` of episodes.
        held_out_fraction: fraction of episodes held out (rounded, at least one each side).
        seed: seed of the permutation.

    Returns:
        ``(train, held_out)``, TensorDicts ``[E_train, ...]`` and ``[E_held_out, ...]``.

    Raises:
        ValueError: if the fraction is not in (0, 1) or there are fewer than 2 episodes.
    """
    if not 0.0 < held_out_fraction < 1.0:
        raise ValueError(f"held_out_fraction must be in (0, 1), got {held_out_fraction}.")
    num = data.batch_size[0] if data.batch_dims else 0
    if num < 2:
        raise ValueError(f"Need at least 2 episodes (dim 0) to split, got {num}.")
    n_test = min(max(1, round(num * held_out_fraction)), num - 1)
    perm = torch.randperm(num, generator=torch.Generator().manual_seed(seed))
    return data[perm[n_test:]], data[perm[:n_test]]


def make_fetch_detection_data(
    name: str = "FetchPickAndPlace",
    *,
    num_random_episodes: int = 100,
    num_scripted_episodes: int = 100,
    max_steps: int = 50,
    seed: int = 0,
    control_kwargs: dict | None = None,
    policy_kwargs: dict | None = None,
    retreat_steps: tuple[int, int] | None = (15, 50),
    progress: bool = False,
    **env_kwargs,
) -> TensorDictBase:
    """Fetch episodes with counterfactual control labels: random, then scripted.

    Each scripted episode draws its own ``retreat_step`` (uniform in ``retreat_steps``; a value
    past the episode end means no retreat), after which the policy lets go and moves up, so
    lifted objects fall without the agent's control.

    Args:
        name: a Fetch task with an object (``FetchPush``, ``FetchPickAndPlace``, ``FetchSlide``,
            ``FetchRotTable``) -- anything :func:`torchrl_oc.envs.make_env` builds with
            ``control_labels=True``.
        num_random_episodes: episodes of uniform random actions.
        num_scripted_episodes: episodes of
            :class:`~torchrl_oc.cai.scripted_policies.FetchPickAndPlacePolicy`.
        max_steps: episode length (also the env's ``max_episode_steps``).
        seed: seeds the env, the policy's noise and the random actions (torch's global RNG is
            restored afterwards).
        control_kwargs: options of
            :class:`~torchrl_oc.envs.control_labels.CounterfactualControlWrapper`.
        policy_kwargs: options of the scripted policy (``noise_std``, ``random_prob``...).
        retreat_steps: ``[low, high)`` range of the per-episode retreat step; ``None`` never
            retreats.
        progress: show progress bars.
        **env_kwargs: more :func:`~torchrl_oc.envs.make_env` options.

    Returns:
        a TensorDict ``[E, T]`` (random episodes first) with the env's keys, including
        ``("next", "control")`` and ``("next", "contact")``, plus ``"scripted"`` ``[E, T, 1]``
        bool marking the scripted episodes.

    Examples:
        >>> data = make_fetch_detection_data(num_random_episodes=1, num_scripted_episodes=1,
        ...                                  max_steps=5)
        >>> data.batch_size, data["next", "control"].dtype
        (torch.Size([2, 5]), torch.bool)
    """
    if num_random_episodes < 0 or num_scripted_episodes < 0:
        raise ValueError("Episode counts must be >= 0.")
    if num_random_episodes + num_scripted_episodes < 1:
        raise ValueError("Ask for at least one episode (random or scripted).")
    env = make_env(
        name,
        control_labels=True,
        control_kwargs=control_kwargs,
        max_episode_steps=max_steps,
        **env_kwargs,
    )
    env.set_seed(seed)
    parts = []
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        if num_random_episodes:
            random_part = collect_episodes(
                env,
                None,
                num_episodes=num_random_episodes,
                max_steps=max_steps,
                progress=progress,
                desc=f"{name} random",
            )
            random_part["scripted"] = torch.zeros(*random_part.shape, 1, dtype=torch.bool)
            parts.append(random_part)
        if num_scripted_episodes:
            generator = torch.Generator().manual_seed(seed + 1)
            episodes = []
            for _ in tqdm(
                range(num_scripted_episodes), desc=f"{name} scripted", disable=not progress
            ):
                retreat = None
                if retreat_steps is not None:
                    low, high = retreat_steps
                    retreat = int(torch.randint(low, high, (1,), generator=generator))
                policy = FetchPickAndPlacePolicy(
                    generator=generator, retreat_step=retreat, **(policy_kwargs or {})
                )
                episodes.append(collect_episodes(env, policy, num_episodes=1, max_steps=max_steps))
            scripted_part = torch.cat(episodes, 0)
            scripted_part["scripted"] = torch.ones(*scripted_part.shape, 1, dtype=torch.bool)
            parts.append(scripted_part)
    env.close()
    return torch.cat(parts, 0)


def make_slide1d_detection_data(
    *,
    num_episodes: int = 1000,
    batch_size: int = 100,
    max_steps: int | None = None,
    seed: int = 0,
    progress: bool = False,
    **env_kwargs,
) -> TensorDictBase:
    """Random-policy episodes of the batched Slide1D env (exact control labels).

    Args:
        num_episodes: episodes to return.
        batch_size: episodes simulated at once (``make_env("Slide1D", batch_size=[B])``).
        max_steps: rollout length; ``None`` = the env's episode length (a long cap, the env
            truncates itself).
        seed: seeds the env and the random actions (torch's global RNG is restored afterwards).
        progress: show a progress bar.
        **env_kwargs: more Slide1D options.

    Returns:
        a TensorDict ``[num_episodes, T]`` with ``"observation"``, ``"achieved_goal"``,
        ``("next", "control")`` and the other env keys.
    """
    env = make_env("Slide1D", batch_size=[batch_size], **env_kwargs)
    env.set_seed(seed)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        data = collect_episodes(
            env,
            None,
            num_episodes=num_episodes,
            max_steps=10_000 if max_steps is None else max_steps,
            progress=progress,
            desc="Slide1D random",
        )
    env.close()
    return data
