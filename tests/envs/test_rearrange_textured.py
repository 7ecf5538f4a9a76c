"""MultiObjectRearrange(scene="textured"): seeded looks, bit-exact resets, unchanged physics."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torchrl.envs.utils import check_env_specs

from torchrl_oc.envs._rearrange_scene import TEXTURES, TexturedLook
from torchrl_oc.envs.multi_object_rearrange import MultiObjectRearrangeEnv

KW = dict(from_pixels=True, segmentation=True, image_size=32, camera_zoom=1.25)


def _episodes(env, seed: int, n_episodes: int = 2, steps: int = 3):
    env.set_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    out = []
    for _ in range(n_episodes):
        td = env.reset()
        out.append(td.clone())
        for _ in range(steps):
            td["action"] = torch.rand(2, generator=gen) * 2 - 1
            td = env.step(td)["next"]
            out.append(td.clone())
    return out


@pytest.fixture(scope="module")
def textured():
    env = MultiObjectRearrangeEnv(3, scene="textured", **KW)
    yield env
    env.close()


def test_same_seed_same_frames_in_another_env(textured):
    other = MultiObjectRearrangeEnv(3, scene="textured", **KW)
    try:
        a, b = _episodes(textured, 4), _episodes(other, 4)
    finally:
        other.close()
    for x, y in zip(a, b):
        for key in ("pixels", "segmentation", "goal_pixels", "observation"):
            assert torch.equal(x[key], y[key]), key
    # and again in the same env, after other episodes: the reset is bit-exact
    c = _episodes(textured, 4)
    assert all(torch.equal(x["pixels"], z["pixels"]) for x, z in zip(a, c))


def test_the_look_changes_per_episode_and_per_seed(textured):
    a = _episodes(textured, 0, n_episodes=3, steps=0)
    b = _episodes(textured, 1, n_episodes=1, steps=0)
    firsts = [td["pixels"] for td in a] + [b[0]["pixels"]]
    for i in range(len(firsts)):
        for j in range(i):
            assert not torch.equal(firsts[i], firsts[j])
    # the background (id 0) has many colours: textures, patches and light, not a plain table
    seg, pixels = a[0]["segmentation"], a[0]["pixels"]
    background = pixels[seg == 0]
    assert torch.unique(background // 32, dim=0).shape[0] >= 6


def test_physics_and_layouts_are_those_of_the_plain_scene(textured):
    plain = MultiObjectRearrangeEnv(3, **KW)
    try:
        p, t = _episodes(plain, 7), _episodes(textured, 7)
    finally:
        plain.close()
    for x, y in zip(p, t):
        for key in ("observation", "desired_goal", "achieved_goal"):
            assert torch.equal(x[key], y[key]), key
        assert not torch.equal(x["pixels"], y["pixels"])
    # the segmentation sees the same entities (pucks, robot); clutter is background
    ids = torch.unique(torch.stack([td["segmentation"] for td in t]))
    assert set(ids.tolist()) <= {0, 1, 2, 3, 4} and {1, 2, 3, 4} <= set(ids.tolist())


def test_specs(textured):
    check_env_specs(textured)


def test_scene_seed_changes_the_texture_set():
    a = MultiObjectRearrangeEnv(1, scene="textured", scene_seed=0, **KW)
    b = MultiObjectRearrangeEnv(1, scene="textured", scene_seed=1, **KW)
    try:
        assert a.sim.model.ntex == b.sim.model.ntex > 0
        assert not np.array_equal(a.sim.model.tex_data, b.sim.model.tex_data)
        assert a.sim.model.ngeom == b.sim.model.ngeom
    finally:
        a.close()
        b.close()


def test_texture_generators_are_seeded():
    for name, make in TEXTURES.items():
        x, y = make(np.random.default_rng(3)), make(np.random.default_rng(3))
        assert x.shape == (64, 64, 3) and x.dtype == np.uint8 and np.array_equal(x, y), name
        assert len(np.unique(x.reshape(-1, 3), axis=0)) >= 2, name
    assert TexturedLook(5).seed == 5


@pytest.mark.parametrize(
    "kw, match",
    [(dict(scene="noisy"), "Unknown scene"), (dict(scene="textured", scene_seed=-1), "scene_seed")],
)
def test_bad_scene_options(kw, match):
    with pytest.raises(ValueError, match=match):
        MultiObjectRearrangeEnv(1, **kw)
