"""Which learned slots are ``present``: what SMORL's goals and sub-goals are made of.

Visual SMORL (https://arxiv.org/abs/2011.14381) draws each training goal from a random present
slot of the episode's first frame, and its evaluation attempts every present slot of the goal
image as a sub-goal. Only the pucks' slots are goals worth learning; the background's cannot be
moved, and a slot that depicts nothing has ``what = 0``. On ``MultiObjectRearrange`` episodes
under random actions, with the ground-truth segmentation, this labels each present slot of the
encoder's frames (and of the goal images) by the entity most of its pixels (those where its mask
is the largest) belong to, for each rule of :data:`torchrl_oc.smorl.SLOT_PRESENCE`, and records
per label the ranges of the soft area, the hard area and the spread ``sqrt(sx * sy)`` of
``where`` that the rules threshold. On the object slots it then fits the goal-space density
both ways (:class:`~torchrl_oc.smorl.GoalSpaceDensity`, pooled and per object with
``what_alpha``) and counts the imagined goals of puck slots that get an arm-like position
(a spread nearer the arm slots' median than the puck slots')::

    python benchmarks/slot_presence.py --encoder benchmarks/results/slots/slots.pt

Writes ``benchmarks/results/slot_presence.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path

import torch
from tqdm.auto import tqdm

from torchrl_oc.smorl import SLOT_PRESENCE, GoalSpaceDensity, make_slot_transform, make_smorl_env
from torchrl_oc.transforms import slot_spread
from torchrl_oc.utils.host import host_info

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "slot_presence.json"
LABELS = ("puck", "robot", "background", "nothing")


def slot_entities(masks: torch.Tensor, segmentation: torch.Tensor) -> list[int]:
    """The entity id of each of the ``K`` slots of one frame: the majority id of its argmax
    pixels, ``-1`` for a slot that is the largest nowhere."""
    if masks.shape[-2:] != segmentation.shape[-2:]:
        masks = torch.nn.functional.interpolate(masks[None], size=segmentation.shape[-2:])[0]
    hard = masks.argmax(0)
    ids = [segmentation[hard == k] for k in range(masks.shape[0])]
    return [int(i.mode().values) if i.numel() else -1 for i in ids]


def label(entity: int, n_objects: int) -> str:
    if entity < 0:
        return "nothing"
    return "background" if entity == 0 else "robot" if entity == n_objects + 1 else "puck"


def frame_stats(slots, segmentation, n_objects, ranges, counts) -> list[str]:
    """Add one frame's slots to the per-label ``ranges`` and the per-frame ``counts``; returns
    the slots' labels."""
    masks = slots["mask"]
    entities = slot_entities(masks, segmentation)
    labels = [label(e, n_objects) for e in entities]
    hard_area = (masks == masks.amax(0, keepdim=True)).float().mean((-2, -1))
    soft_area = masks.mean((-2, -1))
    spread = slot_spread(slots["where"])
    present = slots["present"]
    frame = dict.fromkeys(LABELS, 0)
    for k, lab in enumerate(labels):
        if soft_area[k] >= 0.002 or present[k]:  # every slot that covers something
            for name, value in (("soft", soft_area), ("hard", hard_area), ("spread", spread)):
                ranges[lab][name].append(float(value[k]))
        if present[k]:
            frame[lab] += 1
    pucks_seen = {e for e, lab, p in zip(entities, labels, present.tolist(), strict=True)
                  if lab == "puck" and p}  # fmt: skip
    counts["present"].append(int(present.sum()))
    for lab in LABELS:
        counts[lab].append(frame[lab])
    counts["pucks_with_a_present_slot"].append(len(pucks_seen) / n_objects)
    return labels


def summarise(values: list[float]) -> dict:
    t = torch.tensor(values, dtype=torch.float64)
    return {"n": len(values), "min": float(t.min()), "max": float(t.max()), "mean": float(t.mean())}


def goal_density_check(object_slots, args) -> dict:
    """Imagined goals for the puck slots: the share with an arm-like spread, pooled vs per object."""
    slots = torch.stack([s for s, _ in object_slots])
    puck = torch.tensor([[lab == "puck" for lab in labels] for _, labels in object_slots])
    robot = torch.tensor([[lab == "robot" for lab in labels] for _, labels in object_slots])
    present = slots["present"]
    where, what = slots["where"], slots["what"]
    pucks = puck & present
    puck_median = float(slot_spread(where)[pucks].median())
    robot_median = float(slot_spread(where)[robot & present].median())
    # arm-like: a spread nearer the arm's median than the pucks'
    cut = (puck_median + robot_median) / 2
    out = {"puck_spread_median": puck_median, "robot_spread_median": robot_median}
    out.update(arm_like_above=cut, alpha=args.alpha)
    for name, alpha in (("pooled", None), ("per_object", args.alpha)):
        density = GoalSpaceDensity(4, what_alpha=alpha).fit(
            where, present, what=what, generator=torch.Generator().manual_seed(args.seed)
        )
        goals = density.sample(
            int(pucks.sum()), what=what[pucks], generator=torch.Generator().manual_seed(args.seed)
        )
        out[name] = {
            "goals": goals.shape[0],
            "share_arm_like": float((slot_spread(goals) > cut).float().mean()),
        }
    return out


def measure(args, presence: str) -> dict:
    env = make_smorl_env(
        args.n_objects,
        representation="slots",
        encoder=args.encoder,
        slot_presence=presence,
        max_episode_steps=args.steps,
        segmentation=True,
    )
    env.set_seed(args.seed)
    torch.manual_seed(args.seed)  # the random actions
    encoder = env.transform[0]
    ranges = defaultdict(lambda: defaultdict(list))
    frames, goals = defaultdict(list), defaultdict(list)
    first_goal_share, object_slots = [], []
    for _ in tqdm(range(args.episodes), desc=presence, leave=False):
        with torch.no_grad():
            td = env.rollout(args.steps)
            goal = encoder.encode(td["goal_pixels"][0])
        for t in range(td.shape[0]):
            labels = frame_stats(td["next", "slots"][t], td["next", "segmentation"][t],
                                 args.n_objects, ranges, frames)  # fmt: skip
            object_slots.append((td["next", "slots"][t], labels))
        frame_stats(goal, td["goal_segmentation"][0], args.n_objects, defaultdict(
            lambda: defaultdict(list)), goals)  # fmt: skip
        # the training goal sampler's draw on the first frame: the share that are pucks
        first = td["slots"][0]
        labels = [label(e, args.n_objects) for e in slot_entities(first["mask"],
                                                                  td["segmentation"][0])]  # fmt: skip
        present = [lab for lab, p in zip(labels, first["present"].tolist(), strict=True) if p]
        first_goal_share.append(sum(lab == "puck" for lab in present) / max(len(present), 1))
    env.close()
    mean = lambda v: sum(v) / len(v)  # noqa: E731
    return {
        "options": SLOT_PRESENCE[presence],
        "frames": {k: mean(v) for k, v in frames.items()},
        "goal_images": {k: mean(v) for k, v in goals.items()},
        "training_goals_that_are_pucks": mean(first_goal_share),
        "imagined_puck_goals": goal_density_check(object_slots, args),
        "ranges": {
            label: {name: summarise(v) for name, v in per.items()} for label, per in ranges.items()
        },
    }


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--encoder", type=Path, default=ROOT / "benchmarks/results/slots/slots.pt")
    p.add_argument("--n-objects", type=int, default=2)
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--steps", type=int, default=50)
    p.add_argument("--seed", type=int, default=5)
    p.add_argument("--alpha", type=float, default=0.3, help="what_alpha of the per-object density")
    p.add_argument("--out", type=Path, default=OUT)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    make_slot_transform("slots", args.encoder)  # a clear error before anything runs
    result = {
        "host": host_info(),
        "command": "python benchmarks/slot_presence.py " + " ".join(argv or sys.argv[1:]),
        "encoder": str(args.encoder.resolve().relative_to(ROOT))
        if args.encoder.resolve().is_relative_to(ROOT)
        else str(args.encoder),
        "n_objects": args.n_objects,
        "episodes": args.episodes,
        "steps": args.steps,
        "seed": args.seed,
        "rules": {presence: measure(args, presence) for presence in SLOT_PRESENCE},
    }
    for presence, r in result["rules"].items():
        tqdm.write(
            f"{presence}: frames {r['frames']}, goal images {r['goal_images']}, "
            f"training goals on pucks {r['training_goals_that_are_pucks']:.2f}, imagined puck "
            f"goals {r['imagined_puck_goals']}"
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    return result


if __name__ == "__main__":
    main()
