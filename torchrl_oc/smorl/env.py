"""The SMORL training and evaluation envs: MultiObjectRearrange + slots (+ an imagined goal)."""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Literal

import torch
from torchrl.envs import Compose, EnvBase, TransformedEnv

from torchrl_oc.envs import make_env
from torchrl_oc.smorl.goal_sampler import SMORLGoalSampler
from torchrl_oc.smorl.goal_space import GoalSpaceDensity, UniformGoalBox
from torchrl_oc.smorl.matching_reward import MatchingReward
from torchrl_oc.transforms import GroundTruthSlots, SlotPermanence

__all__ = ["SLOT_PRESENCE", "make_slot_transform", "make_smorl_env"]

#: Which learned slots count as ``present`` (the :class:`SlotEncoderTransform` options): SMORL's
#: goals, sub-goals and attention are over objects. ``"objects"``: slots that are the largest
#: mask somewhere and not spread like the background; ``"area"``: every slot whose soft mask
#: covers 0.2 % of the image (the transform's default), background slots and slots that depict
#: nothing included (``benchmarks/results/slot_presence.json`` counts both on the committed
#: encoder).
SLOT_PRESENCE = {
    "objects": {"present_masks": "hard", "background_spread": 0.4},
    "area": {},
}


def make_slot_transform(
    representation: Literal["gt", "slots"],
    encoder: str | Path | None = None,
    *,
    presence: Literal["objects", "area"] = "objects",
):
    """``GroundTruthSlots()`` for ``"gt"``; the slot encoder transform from ``encoder`` for ``"slots"``.

    ``"slots"`` needs ``torchrl_oc.transforms.SlotEncoderTransform`` (its ``from_checkpoint``)
    and an encoder checkpoint path; both are checked here with a clear error. ``presence``
    picks the rule of :data:`SLOT_PRESENCE` for the learned slots' ``present``.

    Examples:
        >>> type(make_slot_transform("gt")).__name__
        'GroundTruthSlots'
        >>> make_slot_transform("slots")
        Traceback (most recent call last):
        ...
        ValueError: representation='slots' needs an encoder checkpoint: pass encoder=PATH ...
    """
    if representation == "gt":
        return GroundTruthSlots()
    if representation != "slots":
        raise ValueError(f"Unknown representation={representation!r}; choose 'gt' or 'slots'.")
    if presence not in SLOT_PRESENCE:
        raise ValueError(
            f"Unknown presence={presence!r}; choose one of {', '.join(map(repr, SLOT_PRESENCE))}."
        )
    if encoder is None or str(encoder) == "":
        raise ValueError(
            "representation='slots' needs an encoder checkpoint: pass encoder=PATH (--encoder "
            "PATH), a slot model saved with torchrl_oc.modules.save_slot_model."
        )
    transforms = importlib.import_module("torchrl_oc.transforms")
    cls = getattr(transforms, "SlotEncoderTransform", None)
    if cls is None or not hasattr(cls, "from_checkpoint"):
        raise ValueError(
            "representation='slots' needs torchrl_oc.transforms.SlotEncoderTransform."
            "from_checkpoint, which this installation does not have; use representation='gt'."
        )
    if not Path(encoder).exists():
        raise ValueError(f"The encoder checkpoint {encoder} does not exist.")
    return cls.from_checkpoint(encoder, **SLOT_PRESENCE[presence])


def make_smorl_env(
    n_objects: int,
    *,
    mode: Literal["rearrange", "push"] = "rearrange",
    representation: Literal["gt", "slots"] = "gt",
    encoder: str | Path | None = None,
    slot_presence: Literal["objects", "area"] = "objects",
    max_episode_steps: int | None = None,
    slot_permanence: int = 0,
    permanence_alpha: float = 0.3,
    density: GoalSpaceDensity | UniformGoalBox | None = None,
    reward: MatchingReward | None = None,
    generator: torch.Generator | None = None,
    goal_separation: float = 0.0,
    **env_kwargs,
) -> EnvBase:
    """``MultiObjectRearrange`` (``action_mode="xy"``) with slots and, given a density, SMORL goals.

    Reference: SMORL (Zadaianchuk, Seitzer & Martius 2021, https://arxiv.org/abs/2011.14381).
    Without ``density`` it is the evaluation env (slots only); with it the training env: each
    reset imagines a goal slot (:class:`SMORLGoalSampler`) and, with ``reward``, each step is
    rewarded by eq. (7). A module-level function so that collector workers can build it.

    Args:
        n_objects (int): pucks, 1 to 4.

    Keyword Args:
        mode: ``"rearrange"`` or ``"push"``.
        representation: ``"gt"`` (:class:`~torchrl_oc.transforms.GroundTruthSlots`) or
            ``"slots"`` (the slot encoder, from ``encoder``; renders pixels at the encoder's
            image size, and with the ``camera_zoom`` and ``robot_rgba`` its checkpoint records
            unless ``env_kwargs`` set them).
        slot_presence: which learned slots are ``present`` (:data:`SLOT_PRESENCE`).
        max_episode_steps (int, optional): the env's horizon (training: one sub-goal, H).
        slot_permanence (int): with learned slots, hold a slot that vanished (e.g. a puck
            under the gripper) for up to this many steps (:class:`SlotPermanence`, matched by
            ``what`` within ``permanence_alpha``); 0 (default) leaves the slots as encoded.
        density, reward, generator: of :class:`SMORLGoalSampler`.
        goal_separation (float): its ``min_separation`` (metres between an imagined goal and
            the other present slots; 0, the default: off).
        **env_kwargs: other ``MultiObjectRearrange`` options.

    Examples:
        >>> env = make_smorl_env(2, max_episode_steps=5)
        >>> td = env.rollout(5)
        >>> td["slots"].shape
        torch.Size([5, 3])
        >>> env.close()
    """
    slots = make_slot_transform(representation, encoder, presence=slot_presence)
    if representation == "slots":
        size = tuple(slots.image_size)
        asked = env_kwargs.get("image_size", size)
        asked = (asked, asked) if isinstance(asked, int) else tuple(asked)
        if asked != size:
            raise ValueError(
                f"The encoder checkpoint {encoder} was trained on {size[0]}x{size[1]} images, "
                f"but image_size={asked} was asked for: render at the encoder's size or use an "
                "encoder trained at this size."
            )
        env_kwargs["image_size"] = size
        # render the scenes the encoder was trained on (pretrain_slots.py records them)
        meta = getattr(slots, "checkpoint_metadata", {}) or {}
        for option in ("camera_zoom", "robot_rgba"):
            if meta.get(option) is not None:
                env_kwargs.setdefault(option, meta[option])
        env_kwargs.setdefault("from_pixels", True)
        env_kwargs.setdefault("goal_pixels", True)
    base = make_env(
        "MultiObjectRearrange",
        n_objects=n_objects,
        mode=mode,
        action_mode="xy",
        max_episode_steps=max_episode_steps,
        **env_kwargs,
    )
    transforms = [slots]
    if slot_permanence and representation == "slots":
        transforms.append(SlotPermanence(alpha=permanence_alpha, max_age=slot_permanence))
    if density is not None:
        transforms.append(
            SMORLGoalSampler(
                density, reward=reward, generator=generator, min_separation=goal_separation
            )
        )
    return TransformedEnv(base, Compose(*transforms))
