"""Tests of the env registry (torchrl_oc/envs/__init__.py)."""

import pytest

from torchrl_oc.envs import ENV_NAMES, make_env


def test_unknown_name_lists_valid_ones():
    with pytest.raises(ValueError) as info:
        make_env("FetchPusj")
    for name in ENV_NAMES:
        assert name in str(info.value)


def test_names_cover_the_seed_envs():
    for name in [
        "FetchPush",
        "FetchPickAndPlace",
        "FetchRotTable",
        "Slide1D",
        "MultiObjectRearrange",
    ]:
        assert name in ENV_NAMES
