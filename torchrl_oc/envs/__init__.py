"""Environments of the seed thesis as ready-to-use TorchRL envs.

:func:`make_env` is the single entry point; :data:`ENV_NAMES` lists the valid names.
Each factory lives in its own module and is imported lazily, so that building a Slide1D env
never imports MuJoCo.

Examples:
    >>> from torchrl_oc.envs import ENV_NAMES, make_env
    >>> "Slide1D" in ENV_NAMES
    True
    >>> make_env("NoSuchEnv")
    Traceback (most recent call last):
    ...
    ValueError: Unknown environment 'NoSuchEnv'. Valid names: ...
"""

from __future__ import annotations

import importlib

from torchrl.envs import EnvBase

#: env name -> "module:factory" (the factory takes keyword arguments and returns an EnvBase)
_REGISTRY: dict[str, str] = {
    "FetchReach": "torchrl_oc.envs.fetch:make_fetch_env",
    "FetchPush": "torchrl_oc.envs.fetch:make_fetch_env",
    "FetchPickAndPlace": "torchrl_oc.envs.fetch:make_fetch_env",
    "FetchSlide": "torchrl_oc.envs.fetch:make_fetch_env",
    "FetchRotTable": "torchrl_oc.envs.fetch_rot_table:make_fetch_rot_table_env",
    "Slide1D": "torchrl_oc.envs.slide1d:make_slide1d_env",
    "MultiObjectRearrange": "torchrl_oc.envs.multi_object_rearrange:make_multi_object_rearrange_env",
}

#: The names :func:`make_env` accepts.
ENV_NAMES: tuple[str, ...] = tuple(_REGISTRY)


def make_env(name: str, **kwargs) -> EnvBase:
    """Build a ready TorchRL environment by name.

    Every env returned is float32, writes ``("next", "is_success")`` and counts steps in
    ``"step_count"``. Keyword arguments go to the env's factory (see each module).

    Args:
        name: one of :data:`ENV_NAMES`.
        **kwargs: env-specific options (``from_pixels``, ``n_objects``, ``batch_size`` ...).

    Raises:
        ValueError: for an unknown name, listing the valid ones.
    """
    if name not in _REGISTRY:
        raise ValueError(f"Unknown environment {name!r}. Valid names: {', '.join(ENV_NAMES)}.")
    module_name, factory_name = _REGISTRY[name].split(":")
    factory = getattr(importlib.import_module(module_name), factory_name)
    if factory_name == "make_fetch_env":
        return factory(name, **kwargs)
    return factory(**kwargs)


__all__ = ["ENV_NAMES", "make_env"]
