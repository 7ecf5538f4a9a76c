"""Tests of torchrl_oc.transforms.slot_encoder (torchrl's transform checklist on real envs)."""

from __future__ import annotations

import functools

import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs import (
    Compose,
    ExcludeTransform,
    ParallelEnv,
    RenameTransform,
    SerialEnv,
    TransformedEnv,
)
from torchrl.envs.utils import check_env_specs

from torchrl_oc.envs import make_env
from torchrl_oc.modules import GaussianTransitionModel, SlotAutoencoder, save_slot_model
from torchrl_oc.transforms import SlotEncoderTransform, slot_what, slot_where

SIZE = 32
K = 4


@pytest.fixture(autouse=True)
def _one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _model(size=SIZE, seed=0, **kwargs):
    torch.manual_seed(seed)
    kwargs = {"slot_dim": 16, "hidden": 16, "encoder_strides": (2, 2, 1, 1), **kwargs}
    return SlotAutoencoder.build(size, num_slots=K, **kwargs)


def _env(**kwargs):
    kwargs = {"n_objects": 2, "from_pixels": True, "image_size": SIZE, **kwargs}
    return make_env("MultiObjectRearrange", **kwargs)


def _env_with_transform(path, **kwargs):
    """Worker env with the transform inside (picklable through functools.partial)."""
    return TransformedEnv(
        _env(**kwargs), SlotEncoderTransform.from_checkpoint(path, recurrent=True)
    )


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    return save_slot_model(tmp_path_factory.mktemp("slots") / "slots.pt", _model(), steps=0)


@pytest.fixture(scope="module")
def frames():
    """Real 32x32 frames of MultiObjectRearrange, [6, H, W, 3] uint8."""
    env = _env(n_objects=3)
    env.set_seed(0)
    td = env.rollout(6)
    env.close()
    return td["pixels"]


def _check_slots(slots, batch, mask_size=(SIZE, SIZE)):
    assert slots.batch_size == (*batch, K)
    assert slots["embedding"].shape == (*batch, K, 16)
    assert slots["mask"].shape == (*batch, K, *mask_size)
    assert slots["where"].shape == (*batch, K, 4)
    assert slots["what"].shape == (*batch, K, 3)
    assert slots["present"].shape == (*batch, K) and slots["present"].dtype == torch.bool
    torch.testing.assert_close(slots["mask"].sum(-3), torch.ones(*batch, *mask_size))
    assert (slots["where"].abs() <= 1).all() and (slots["where"][..., 2:] >= 0).all()
    assert ((slots["what"] >= 0) & (slots["what"] <= 1)).all()


class TestAlone:
    @pytest.mark.parametrize("batch", [(), (2,), (2, 3)])
    def test_any_batch_shape(self, frames, batch):
        transform = SlotEncoderTransform(_model())
        n = int(torch.tensor(batch).prod()) if batch else 1
        pixels = frames[:n].reshape(*batch, SIZE, SIZE, 3)
        out = transform(TensorDict(pixels=pixels, batch_size=batch))
        _check_slots(out["slots"], batch)
        assert not out["slots", "embedding"].requires_grad

    def test_pixels_deeper_than_the_batch(self, frames):
        transform = SlotEncoderTransform(_model())
        out = transform(TensorDict(pixels=frames, batch_size=[]))
        _check_slots(out["slots"], (6,))

    def test_encoding_is_per_image_and_deterministic(self, frames):
        transform = SlotEncoderTransform(_model())
        alone = transform.encode(frames[2])
        batched = transform.encode(frames)
        torch.testing.assert_close(batched[2]["embedding"], alone["embedding"])
        torch.testing.assert_close(batched[2]["mask"], alone["mask"])
        other_seed = SlotEncoderTransform(_model(), seed=1).encode(frames[2])
        assert not torch.allclose(other_seed["embedding"], alone["embedding"])
        random = SlotEncoderTransform(_model(), init="random")
        torch.manual_seed(0)
        first = random.encode(frames[2])["embedding"]
        assert not torch.allclose(random.encode(frames[2])["embedding"], first)

    def test_uint8_channels_last_equals_float_channels_first(self, frames):
        transform = SlotEncoderTransform(_model())
        a = transform.encode(frames)
        b = transform.encode(frames.permute(0, 3, 1, 2).float() / 255)
        for key in ("embedding", "mask", "where", "what", "present"):
            torch.testing.assert_close(a[key], b[key])

    def test_outputs_follow_the_model(self, frames):
        model = _model()
        transform = SlotEncoderTransform(model)
        out = transform.encode(frames)
        pixels = frames.permute(0, 3, 1, 2).float() / 255
        reference = model(pixels, transform._initial_slots(6))
        torch.testing.assert_close(out["embedding"], reference.slots)
        torch.testing.assert_close(out["mask"], reference.masks)
        torch.testing.assert_close(out["where"], slot_where(reference.masks))
        torch.testing.assert_close(out["what"], slot_what(reference.masks, pixels, hard=True))
        soft = SlotEncoderTransform(model, what_masks="soft").encode(frames)["what"]
        torch.testing.assert_close(soft, slot_what(reference.masks, pixels))
        area = reference.masks.mean((-2, -1))
        assert torch.equal(out["present"], area >= transform.present_threshold)
        # a threshold above every slot's area marks them all absent
        high = SlotEncoderTransform(model, present_threshold=float(area.max()) + 1e-3)
        assert not high.encode(frames)["present"].any()

    def test_present_hard_masks_and_background_spread(self, frames):
        model = _model()
        init = SlotEncoderTransform(model)._initial_slots(6)
        masks = model(frames.permute(0, 3, 1, 2).float() / 255, init).masks
        largest = masks == masks.amax(-3, keepdim=True)
        hard = SlotEncoderTransform(model, present_masks="hard").encode(frames)
        assert torch.equal(hard["present"], largest.float().mean((-2, -1)) >= 0.002)
        # a threshold above every slot's soft area but at most a winning slot's hard area
        soft_max = float(masks.mean((-2, -1)).max())
        high = SlotEncoderTransform(
            model, present_masks="hard", present_threshold=min(soft_max + 1e-3, 1.0)
        ).encode(frames)
        hard_area = largest.float().mean((-2, -1))
        assert torch.equal(high["present"], hard_area >= min(soft_max + 1e-3, 1.0))
        where = slot_where(masks)
        spread = (where[..., 2] * where[..., 3]).sqrt()
        cut = float(spread.median())
        kept = SlotEncoderTransform(model, background_spread=cut).encode(frames)
        assert torch.equal(kept["present"], (masks.mean((-2, -1)) >= 0.002) & (spread <= cut))
        assert kept["present"].sum() < SlotEncoderTransform(model).encode(frames)["present"].sum()

    def test_present_rules_on_synthetic_masks(self):
        # slot 0: the whole background, slot 1: a 2x2 object, slot 2: a faint mask winning nowhere
        masks = torch.zeros(1, 3, 8, 8)
        masks[0, 0] = 0.9
        masks[0, 1, 3:5, 3:5] = 0.95
        masks[0, 0, 3:5, 3:5] = 0.0
        masks[0, 2] = 1.0 - masks[0, :2].sum(0)
        where = slot_where(masks)
        rules = dict(present_threshold=0.02)
        soft = SlotEncoderTransform(_model(), **rules)._present(masks, where)
        hard = SlotEncoderTransform(_model(), present_masks="hard", **rules)._present(masks, where)
        objects = SlotEncoderTransform(
            _model(), present_masks="hard", background_spread=0.4, **rules
        )._present(masks, where)
        assert soft.tolist() == [[True, True, True]]
        assert hard.tolist() == [[True, True, False]]
        assert objects.tolist() == [[False, True, False]]

    def test_attention_masks(self, frames):
        model = _model()
        transform = SlotEncoderTransform(model, mask_source="attention")
        out = transform.encode(frames)
        _check_slots(out, (6,), mask_size=(8, 8))  # the 8x8 feature map of strides (2, 2, 1, 1)
        pixels = frames.permute(0, 3, 1, 2).float() / 255
        reference = model(pixels, transform._initial_slots(6))
        torch.testing.assert_close(out["mask"], reference.attention)
        torch.testing.assert_close(out["embedding"], reference.slots)
        torch.testing.assert_close(out["what"], slot_what(reference.attention, pixels, hard=True))
        env = TransformedEnv(_env(), SlotEncoderTransform(model, mask_source="attention"))
        check_env_specs(env, seed=0)
        assert env.observation_spec["slots", "mask"].shape == (K, 8, 8)
        env.close()

    def test_number_of_slots_and_keys_are_configurable(self, frames):
        transform = SlotEncoderTransform(
            _model(), in_keys=[("obs", "image")], out_keys=[("obs", "objects")], num_slots=6
        )
        td = TensorDict({"obs": {"image": frames}}, batch_size=[6])
        out = transform(td)["obs", "objects"]
        assert out.batch_size == (6, 6) and out["mask"].shape == (6, 6, SIZE, SIZE)

    def test_frozen_by_default(self, frames):
        model = _model()
        transform = SlotEncoderTransform(model)
        assert not any(p.requires_grad for p in model.parameters())
        transform.train()
        assert not model.training and not transform.encode(frames)["embedding"].requires_grad
        trainable = SlotEncoderTransform(_model(), frozen=False)
        out = trainable.encode(frames)["embedding"]
        out.sum().backward()
        assert trainable.model.slot_attention.to_q.weight.grad is not None

    def test_in_compose(self, frames):
        transform = Compose(
            SlotEncoderTransform(_model()),
            ExcludeTransform("pixels"),
            RenameTransform(["slots"], ["objects"]),
        )
        out = transform(TensorDict(pixels=frames, batch_size=[6]))
        assert "pixels" not in out.keys()
        _check_slots(out["objects"], (6,))


class TestSlotGeometry:
    def test_where_is_the_centroid_of_a_synthetic_mask(self):
        h, w = 16, 20
        masks = torch.zeros(2, h, w)
        masks[0, 3:8, 10:14] = 1.0  # rows 3..7, cols 10..13
        masks[1, 12, 2] = 1.0
        where = slot_where(masks)
        cols = (torch.arange(10, 14) * 2 + 1) / w - 1  # cell centres in [-1, 1]
        rows = (torch.arange(3, 8) * 2 + 1) / h - 1
        torch.testing.assert_close(where[0, :2], torch.stack((cols.mean(), rows.mean())))
        torch.testing.assert_close(
            where[0, 2:], torch.stack((cols.std(unbiased=False), rows.std(unbiased=False)))
        )
        torch.testing.assert_close(where[1], torch.tensor([5 / w - 1, 25 / h - 1, 0.0, 0.0]))
        # a scaled mask has the same centroid; a full-image mask is centred with spread 1/sqrt(3)
        torch.testing.assert_close(slot_where(masks * 0.3), where)
        full = slot_where(torch.ones(1, 64, 64))[0]
        torch.testing.assert_close(full[:2], torch.zeros(2), atol=1e-6, rtol=0)
        torch.testing.assert_close(full[2:], torch.full((2,), (1 / 3 - 1 / (3 * 64**2)) ** 0.5))

    def test_where_does_not_depend_on_the_mask_resolution(self):
        coarse = torch.zeros(1, 8, 8)
        coarse[0, 2:4, 5:7] = 1.0
        fine = coarse.repeat_interleave(8, -2).repeat_interleave(8, -1)  # the same region, 64x64
        torch.testing.assert_close(slot_where(coarse)[..., :2], slot_where(fine)[..., :2])

    def test_what_is_the_mask_weighted_mean_colour(self):
        g = torch.Generator().manual_seed(0)
        pixels = torch.rand(2, 3, 8, 8, generator=g)
        masks = torch.rand(2, 5, 8, 8, generator=g).softmax(1)
        what = slot_what(masks, pixels)
        expected = (masks[:, :, None] * pixels[:, None]).sum((-2, -1)) / masks.sum((-2, -1))[
            ..., None
        ]
        torch.testing.assert_close(what, expected)
        # a coarser mask sees the image area-averaged to its grid
        coarse = torch.rand(2, 5, 4, 4, generator=g)
        pooled = pixels.reshape(2, 3, 4, 2, 4, 2).mean((3, 5))
        torch.testing.assert_close(slot_what(coarse, pixels), slot_what(coarse, pooled))

    def test_hard_what_counts_each_pixel_for_its_argmax_slot(self):
        g = torch.Generator().manual_seed(0)
        pixels = torch.rand(2, 3, 8, 8, generator=g)
        masks = torch.rand(2, 5, 8, 8, generator=g)
        masks[:, 4] = 0.0  # slot 4 is largest nowhere
        masks[:, 4, 0, 0] = 1e-3
        masks = masks / masks.sum(1, keepdim=True)
        winner = masks.argmax(1, keepdim=True) == torch.arange(5)[:, None, None]
        weights = torch.where(winner, masks, 0.0)
        expected = (weights[:, :, None] * pixels[:, None]).sum((-2, -1)) / weights.sum((-2, -1))[
            ..., None
        ]
        hard = slot_what(masks, pixels, hard=True)
        torch.testing.assert_close(hard[:, :4], expected[:, :4])
        # ... and a slot that wins no pixel depicts nothing: 0, not a division by zero
        torch.testing.assert_close(hard[:, 4], torch.zeros(2, 3))
        assert not torch.allclose(hard[:, :4], slot_what(masks, pixels)[:, :4])

    def test_bad_what_masks(self):
        with pytest.raises(ValueError, match="what_masks must be 'hard' or 'soft'"):
            SlotEncoderTransform(_model(), what_masks="argmax")
        with pytest.raises(ValueError, match="present_masks must be 'hard' or 'soft'"):
            SlotEncoderTransform(_model(), present_masks="argmax")
        for bad in (0, -0.1, "0.4", True):
            with pytest.raises(ValueError, match="background_spread is a spread"):
                SlotEncoderTransform(_model(), background_spread=bad)

    def test_what_of_a_moved_object_is_unchanged(self):
        pixels = torch.zeros(2, 3, 16, 16)
        pixels[0, :, 2:5, 2:5] = torch.tensor([0.9, 0.2, 0.1])[:, None, None]
        pixels[1, :, 10:13, 8:11] = torch.tensor([0.9, 0.2, 0.1])[:, None, None]
        masks = (pixels.sum(1, keepdim=True) > 0).float()
        what, where = slot_what(masks, pixels), slot_where(masks)
        torch.testing.assert_close(what[0], what[1])
        assert not torch.allclose(where[0], where[1])


class TestEnv:
    def test_transformed_env(self):
        env = TransformedEnv(_env(), SlotEncoderTransform(_model()))
        check_env_specs(env, seed=0)
        spec = env.observation_spec["slots"]
        assert spec.shape == (K,) and spec["present"].dtype == torch.bool
        assert spec["mask"].shape == (K, SIZE, SIZE)
        reset = env.reset()
        _check_slots(reset["slots"], ())
        td = env.rollout(3)
        _check_slots(td["next", "slots"], (3,))
        env.close()

    def test_compose_on_env_with_goal_image(self):
        env = TransformedEnv(
            _env(),
            Compose(
                SlotEncoderTransform(
                    _model(), in_keys=["pixels", "goal_pixels"], out_keys=["slots", "goal_slots"]
                ),
                ExcludeTransform("goal_pixels"),
            ),
        )
        check_env_specs(env, seed=0)
        td = env.rollout(2)
        _check_slots(td["next", "goal_slots"], (2,))
        assert "goal_pixels" not in td.keys()
        env.close()

    # ParallelEnv spends ~40-60 s starting its spawned workers on 2 busy cores: marked slow; the
    # SerialEnv case runs the same checks by default
    def test_unchanged_images_keep_their_slots(self, checkpoint):
        """The constant goal image is encoded at reset only; changed frames are re-encoded."""
        transform = SlotEncoderTransform.from_checkpoint(
            checkpoint,
            in_keys=["pixels", "goal_pixels"],
            out_keys=["slots", "goal_slots"],
            reuse_unchanged=True,
            recurrent=True,  # re-encoding would move the goal slots: reusing keeps them
        )
        env = TransformedEnv(SerialEnv(2, _env), transform)
        check_env_specs(env, seed=0)
        td = env.rollout(3)
        ref = SlotEncoderTransform.from_checkpoint(checkpoint)
        reset_goal = ref.encode(td["goal_pixels"][:, 0])["embedding"]
        for t in range(3):
            torch.testing.assert_close(td["next", "goal_slots", "embedding"][:, t], reset_goal)
        step = ref.encode(td["next", "pixels"], td["slots", "embedding"])
        torch.testing.assert_close(td["next", "slots", "embedding"], step["embedding"])
        again = ref.encode(td["goal_pixels"][:, 0], reset_goal)
        assert not torch.allclose(again["embedding"], reset_goal)  # re-encoding would move it
        # one env's frame unchanged, the other's changed: only the changed one is re-encoded
        root = td[:, -1].exclude("next")
        nxt = td[:, -1]["next"].clone()
        nxt["pixels"][0] = root["pixels"][0]
        out = transform._step(root, nxt.exclude("slots"))
        torch.testing.assert_close(out["slots", "embedding"][0], root["slots", "embedding"][0])
        expected = ref.encode(nxt["pixels"][1], root["slots", "embedding"][1])
        torch.testing.assert_close(out["slots", "embedding"][1], expected["embedding"])
        env.close()

    @pytest.mark.parametrize(
        "batched", [SerialEnv, pytest.param(ParallelEnv, marks=pytest.mark.slow)]
    )
    def test_batched_env_inside_and_outside(self, batched, checkpoint):
        """The transform inside every worker env and outside the batched env, together.

        Episodes of 2 and 3 steps, so the outer transform sees partial resets; it must give the
        slots the inner transforms (one unbatched env each, full resets) give.
        """
        kwargs = {"mp_start_method": "spawn"} if batched is ParallelEnv else {}
        workers = [
            functools.partial(_env_with_transform, checkpoint, max_episode_steps=n) for n in (2, 3)
        ]
        outer = SlotEncoderTransform.from_checkpoint(
            checkpoint, recurrent=True, out_keys=["outer_slots"]
        )
        env = TransformedEnv(batched(2, workers, **kwargs), outer)
        try:
            check_env_specs(env, seed=0)
            td = env.rollout(5, break_when_any_done=False)
            assert td["next", "done"].any() and not td["next", "done"].all()
            _check_slots(td["next", "slots"], (2, 5))
            for key in ("embedding", "mask", "where", "what", "present"):
                # batched and unbatched float sums differ in the last bits; hard ``what``
                # (each pixel for its argmax slot) turns that into a flipped pixel at near-ties
                tol = {"atol": 1e-2, "rtol": 0} if key == "what" else {}
                outer, inner = td["next", "outer_slots", key], td["next", "slots", key]
                torch.testing.assert_close(outer, inner, **tol)
                torch.testing.assert_close(td["outer_slots", key], td["slots", key], **tol)
            # recurrence ran inside the workers: each step starts from the previous slots
            ref = SlotEncoderTransform.from_checkpoint(checkpoint)
            expected = ref.encode(td["next", "pixels"][:, 1], td["slots", "embedding"][:, 1])
            torch.testing.assert_close(
                td["next", "slots", "embedding"][:, 1], expected["embedding"]
            )
        finally:
            env.close()


class TestCollector:
    def test_collector_batches_carry_recurrent_slots(self, checkpoint):
        base = SerialEnv(2, functools.partial(_env, max_episode_steps=2))
        env = TransformedEnv(
            base,
            Compose(
                SlotEncoderTransform.from_checkpoint(checkpoint, recurrent=True),
                ExcludeTransform("goal_pixels"),
            ),
        )
        collector = Collector(env, None, frames_per_batch=6, total_frames=12)
        ref = SlotEncoderTransform.from_checkpoint(checkpoint)
        try:
            for batch in collector:
                assert batch["next", "slots"].batch_size == (2, 3, K)
                step = ref.encode(batch["next", "pixels"], batch["slots", "embedding"])
                torch.testing.assert_close(batch["next", "slots", "embedding"], step["embedding"])
                # the first step of every episode starts from fresh slots
                first = batch["step_count"].squeeze(-1) == 0
                assert first.any()
                fresh = ref.encode(batch["pixels"][first])
                torch.testing.assert_close(batch["slots", "embedding"][first], fresh["embedding"])
        finally:
            collector.shutdown()  # closes the env too


class TestRecurrent:
    def test_slots_carry_over_and_reset_with_the_episode(self, checkpoint):
        """Two envs with episodes of 2 and 3 steps: partial resets at different steps."""
        base = SerialEnv(
            2,
            [
                functools.partial(_env, max_episode_steps=2),
                functools.partial(_env, max_episode_steps=3),
            ],
        )
        env = TransformedEnv(base, SlotEncoderTransform.from_checkpoint(checkpoint, recurrent=True))
        env.set_seed(0)
        td = env.rollout(7, break_when_any_done=False)
        ref = SlotEncoderTransform.from_checkpoint(checkpoint)  # same model, fresh slots
        done = td["next", "done"].squeeze(-1)
        assert done[0].tolist() == [False, True] * 3 + [False]
        assert done[1].tolist() == [False, False, True] * 2 + [False]
        for i in range(2):
            for t in range(7):
                # every step starts from the slots of the step before
                step = ref.encode(td["next", "pixels"][i, t], td["slots", "embedding"][i, t])
                torch.testing.assert_close(
                    td["next", "slots", "embedding"][i, t], step["embedding"]
                )
                torch.testing.assert_close(td["next", "slots", "mask"][i, t], step["mask"])
                if t == 0:
                    continue
                if done[i, t - 1]:  # this env was reset: fresh slots on the new first frame
                    fresh = ref.encode(td["pixels"][i, t])
                    torch.testing.assert_close(td["slots", "embedding"][i, t], fresh["embedding"])
                else:  # the other env's reset left its slots alone
                    torch.testing.assert_close(
                        td["slots", "embedding"][i, t], td["next", "slots", "embedding"][i, t - 1]
                    )
        # and the recurrence matters: the carried slots differ from a fresh encoding
        fresh = ref.encode(td["next", "pixels"][:, 0])["embedding"]
        assert not torch.allclose(td["next", "slots", "embedding"][:, 0], fresh)
        env.close()

    def test_non_recurrent_steps_start_fresh(self, checkpoint):
        env = TransformedEnv(_env(), SlotEncoderTransform.from_checkpoint(checkpoint))
        td = env.rollout(3)
        ref = SlotEncoderTransform.from_checkpoint(checkpoint)
        expected = ref.encode(td["next", "pixels"])
        torch.testing.assert_close(td["next", "slots", "embedding"], expected["embedding"])
        env.close()


class TestReplayBuffer:
    def test_transform_on_sample(self, frames):
        transform = SlotEncoderTransform(_model())
        rb = ReplayBuffer(storage=LazyTensorStorage(16), batch_size=4, transform=transform)
        rb.extend(TensorDict(pixels=frames, index=torch.arange(6), batch_size=[6]))
        sample = rb.sample()
        _check_slots(sample["slots"], (4,))
        expected = transform.encode(frames[sample["index"]])
        torch.testing.assert_close(sample["slots", "embedding"], expected["embedding"])
        assert "slots" not in rb.storage[:].keys()  # the storage keeps the pixels only


class TestCheckpoint:
    def test_round_trip(self, tmp_path, frames):
        model = _model()
        path = save_slot_model(tmp_path / "slots.pt", model, config={"lr": 4e-4})
        loaded = SlotEncoderTransform.from_checkpoint(path, architecture=SlotAutoencoder)
        assert loaded.checkpoint_metadata["config"] == {"lr": 4e-4}
        a, b = SlotEncoderTransform(model).encode(frames), loaded.encode(frames)
        for key in ("embedding", "mask", "where", "what"):
            torch.testing.assert_close(a[key], b[key])

    def test_another_architecture_is_refused(self, tmp_path):
        path = save_slot_model(tmp_path / "slots.pt", _model())
        with pytest.raises(ValueError, match="holds a SlotAutoencoder but architecture='Dinosaur'"):
            SlotEncoderTransform.from_checkpoint(path, architecture="Dinosaur")
        payload = torch.load(path, weights_only=False)
        payload["build_kwargs"]["slot_dim"] = 32  # weights that do not fit the architecture
        torch.save(payload, path)
        with pytest.raises(ValueError, match="do not fit SlotAutoencoder"):
            SlotEncoderTransform.from_checkpoint(path)


class TestBadInput:
    def test_float_pixels_above_one(self, frames):
        transform = SlotEncoderTransform(_model())
        with pytest.raises(ValueError, match=r"float pixels must be in \[0, 1\].*divide"):
            transform.encode(frames.float())
        with pytest.raises(TypeError, match="uint8 in \\[0, 255\\] or float"):
            transform.encode(frames.long())

    def test_wrong_image_size_or_channels(self, frames):
        transform = SlotEncoderTransform(_model())
        with pytest.raises(ValueError, match="built for 32x32 images with 3 channels"):
            transform.encode(frames[..., :16, :16, :])
        with pytest.raises(ValueError, match="built for 32x32 images with 3 channels"):
            transform.encode(torch.cat([frames, frames[..., :1]], -1))
        with pytest.raises(ValueError, match="channels_last=True"):
            SlotEncoderTransform(_model(), channels_last=True).encode(frames.permute(0, 3, 1, 2))
        env = TransformedEnv(_env(image_size=48), SlotEncoderTransform(_model()))
        with pytest.raises(ValueError, match=r"needs 32x32 images.*Resize"):
            env.observation_spec  # noqa: B018
        env.close()

    def test_env_without_pixels(self):
        env = TransformedEnv(_env(from_pixels=False), SlotEncoderTransform(_model()))
        with pytest.raises(KeyError, match="from_pixels=True"):
            env.observation_spec  # noqa: B018
        env.close()

    def test_ambiguous_layout_needs_channels_last(self):
        model = _model(size=3, encoder_strides=(1, 1, 1, 1), broadcast_size=3)
        pixels = torch.randint(0, 256, (2, 3, 3, 3), dtype=torch.uint8)  # H = W = C = 3
        with pytest.raises(ValueError, match="fits both.*pass channels_last"):
            SlotEncoderTransform(model).encode(pixels)
        last = SlotEncoderTransform(model, channels_last=True).encode(pixels)
        first = SlotEncoderTransform(model, channels_last=False).encode(pixels.permute(0, 3, 1, 2))
        torch.testing.assert_close(last["embedding"], first["embedding"])

    def test_not_a_slot_model(self):
        with pytest.raises(TypeError, match="no build_kwargs"):
            SlotEncoderTransform(GaussianTransitionModel(4, 2, 3))
        model = _model()
        del model.build_kwargs
        with pytest.raises(TypeError, match="build the model with its build"):
            SlotEncoderTransform(model)
        with pytest.raises(ValueError, match="same length"):
            SlotEncoderTransform(_model(), in_keys=["pixels", "goal_pixels"])


def test_committed_encoder_finds_the_pucks_on_real_frames():
    """The committed checkpoint (benchmarks/results/slots/slots.pt) on fresh rendered frames."""
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "benchmarks" / "results" / "slots" / "slots.pt"
    transform = SlotEncoderTransform.from_checkpoint(path)
    meta = transform.checkpoint_metadata
    env = make_env(
        "MultiObjectRearrange",
        n_objects=3,
        from_pixels=True,
        segmentation=True,
        goal_pixels=False,
        image_size=tuple(transform.image_size),
        camera_zoom=meta["camera_zoom"],
        robot_rgba=meta["robot_rgba"],
    )
    env.set_seed(7)
    td = env.rollout(3)
    slots = transform.encode(td["pixels"])  # [T, K]
    h, w = transform.image_size
    for t in range(td.shape[0]):
        seg = td["segmentation"][t]
        for puck in (1, 2, 3):
            ys, xs = torch.nonzero(seg == puck, as_tuple=True)
            if ys.numel() < 20:  # mostly under the arm
                continue
            centre = torch.stack(((xs + 0.5) / w * 2 - 1, (ys + 0.5) / h * 2 - 1)).mean(1)
            where = slots["where"][t, :, :2]
            present = slots["present"][t]
            dist = ((where - centre).norm(dim=-1) * w / 2).masked_fill(~present, float("inf"))
            assert dist.min() < 2.0, f"frame {t}, puck {puck}: nearest slot {dist.min():.1f} px"
            # that slot's `what` is the puck's colour
            colour = td["pixels"][t][seg == puck].float().mean(0) / 255
            assert (slots["what"][t, dist.argmin()] - colour).abs().max() < 0.1
    env.close()


@pytest.mark.slow  # inductor compiles C++ for the CPU: minutes on the shared 2 cores
def test_compiled_grouping_matches_eager_and_pickles(frames):
    import pickle

    eager = SlotEncoderTransform(_model())
    compiled = SlotEncoderTransform(_model(), compile=True)
    td = TensorDict(pixels=frames[:2], batch_size=[2])
    a, b = compiled(td.clone())["slots"], eager(td.clone())["slots"]
    assert compiled._compiled_group is not None
    for key in ("embedding", "mask", "where"):
        torch.testing.assert_close(a[key], b[key], atol=1e-4, rtol=1e-4)
    # hard `what` turns float noise into a flipped pixel at a near-tie of two masks
    torch.testing.assert_close(a["what"], b["what"], atol=1e-2, rtol=0)
    assert (a["present"] == b["present"]).all()
    copy = pickle.loads(pickle.dumps(compiled))
    assert copy.compile and copy._compiled_group is None  # compiles again when used
