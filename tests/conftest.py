"""Shared test setup: headless rendering is chosen by importing torchrl_oc first."""

import pytest

import torchrl_oc  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)


@pytest.fixture(scope="module")
def frames_dir(tmp_path_factory):
    """Real frames (1 and 2 pucks, 32x32) in a folder, as ``--frames`` reads them; collected
    once per test module."""
    from torchrl_oc.utils.slot_data import collect_slot_frames, save_slot_frames

    path = tmp_path_factory.mktemp("frames")
    kw = {"image_size": 32}
    save_slot_frames(
        path / "train.pt", collect_slot_frames((1, 2), episodes=2, steps=4, env_kwargs=kw)
    )
    save_slot_frames(
        path / "eval.pt", collect_slot_frames((1, 2), episodes=1, steps=3, seed=1, env_kwargs=kw)
    )
    return path
