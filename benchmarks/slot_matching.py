"""Does eq. 7 still match a puck's learned slot when the gripper touches the puck?

Visual SMORL (https://arxiv.org/abs/2011.14381) rewards a puck goal with ``-||where - goal||``
only while the goal puck is matched (a present slot within ``alpha`` of the goal's ``what``);
an unmatched step gets ``r_no_goal`` (-1.5), a worse reward than any matched distance here. If
the gripper hid or recoloured the goal puck's slot whenever it touched the puck, the reward would
punish every push, and the policy would learn to keep the arm away from the pucks, which the
visual runs did for tens of thousands of env steps (``benchmarks/results/smorl/README.md``).

This drives the gripper into a puck in each episode (scripted: toward a chosen puck, through its
centre, with some noise), and for every frame and every puck takes the goal ``what`` of that
puck's slot in the episode's first frame (the slot most of whose argmax pixels are the puck, in
the ground-truth segmentation), matches it with :class:`~torchrl_oc.smorl.MatchingReward`, and
records the gripper's xy distance to the puck. Per distance band it reports the share of
(frame, puck) pairs that are matched, matched to the puck's own slot in this frame (not the
other puck's or the arm's), or matched to a held slot. With ``--slot-permanence N`` the slots go through
:class:`~torchrl_oc.transforms.SlotPermanence` (``max_age=N``) first::

    python benchmarks/slot_matching.py --encoder benchmarks/results/slots/slots.pt
    python benchmarks/slot_matching.py --slot-permanence 20 \
        --out benchmarks/results/slot_matching_permanence.json

Writes ``benchmarks/results/slot_matching.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch
from slot_presence import label, slot_entities
from tqdm.auto import tqdm

from torchrl_oc.envs.multi_object_rearrange import observation_slices
from torchrl_oc.smorl import MatchingReward, make_slot_transform, make_smorl_env
from torchrl_oc.utils.host import host_info

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "slot_matching.json"
#: gripper-puck xy distance bands (metres); the puck radius is about 0.05
BANDS = (0.0, 0.05, 0.07, 0.1, 0.2, float("inf"))


def scripted_action(obs, puck_xy, n_objects, noise, generator) -> torch.Tensor:
    """Toward ``puck_xy`` and on through it (the unit direction), plus Gaussian noise."""
    gripper = obs[observation_slices(n_objects)["gripper_pos"]][:2]
    step = puck_xy - gripper
    action = step / step.norm().clamp_min(1e-6)
    action = action + noise * torch.randn(2, generator=generator)
    return action.clamp(-1, 1)


def run_episode(env, args, generator) -> list[tuple]:
    """One scripted episode, per (frame, puck): gripper-puck distance, matched, matched to its
    own slot, the matched slot's label, whether the puck is the majority of some slot's argmax
    pixels, whether such a slot is present, the nearest ``what`` distance of its present slots
    to the goal (nan if none), the puck's pixels in the ground-truth segmentation, and whether
    the match is a held slot (``SlotPermanence``, age > 0)."""
    td = env.reset()
    n = args.n_objects
    first_entities = slot_entities(td["slots", "mask"], td["segmentation"])
    goal_what = {}
    for k in range(n):  # entity ids: 0 background, 1..n pucks, n + 1 robot
        slots_k = [s for s, e in enumerate(first_entities) if e == k + 1]
        if slots_k:
            goal_what[k] = td["slots", "what"][slots_k[0]]
    target = int(torch.randint(n, (1,), generator=generator))
    reward = MatchingReward(alpha=args.alpha)
    rows = []
    for _ in range(args.steps):
        obs = td["observation"]
        puck_xy = td["objects", "position"][target]
        td["action"] = scripted_action(obs, puck_xy, n, args.noise, generator)
        td = env.step(td)["next"]
        slots = td["slots"]
        # held slots (SlotPermanence: age > 0) carry an old mask: label the fresh ones only
        age = slots.get("age", torch.zeros(slots.shape, dtype=torch.long))
        fresh = (age == 0).float()[:, None, None]
        entities = slot_entities(slots["mask"] * fresh, td["segmentation"])
        entities = [e if a == 0 else -1 for e, a in zip(entities, age.tolist(), strict=True)]
        gripper = td["observation"][observation_slices(n)["gripper_pos"]][:2]
        for k, what in goal_what.items():
            _, matched, index = reward.match(
                slots["what"], slots["where"], slots["present"], what, slots["where"][0, :2]
            )
            entity = entities[int(index)]
            dist = float((td["objects", "position"][k] - gripper).norm())
            own = bool(matched) and entity == k + 1
            held = bool(matched) and int(age[int(index)]) > 0
            # the puck's own slots this frame: is one present, and how far is its what?
            mine = [s for s, e in enumerate(entities) if e == k + 1]
            present = [s for s in mine if slots["present"][s]]
            what_dist = min(
                (float((slots["what"][s] - what).norm()) for s in present), default=float("nan")
            )
            visible = int((td["segmentation"] == k + 1).sum())  # the puck's pixels in view
            rows.append((dist, bool(matched), own, label(entity, n), bool(mine), bool(present),
                         what_dist, visible, held))  # fmt: skip
        if td["done"].any():
            break
    return rows


def _median(values: list[float]) -> float | None:
    return float(torch.tensor(values).median()) if values else None


def _mean(values: list[float]) -> float | None:
    return sum(values) / len(values) if values else None


def summarise(rows) -> list[dict]:
    out = []
    for lo, hi in zip(BANDS[:-1], BANDS[1:], strict=True):
        band = [r for r in rows if lo <= r[0] < hi]
        if not band:
            out.append({"band_m": [lo, hi], "n": 0})
            continue
        matched = [r for r in band if r[1]]
        out.append(
            {
                "band_m": [lo, hi],
                "n": len(band),
                "matched": len(matched) / len(band),
                "matched_own_slot": sum(r[2] for r in band) / len(band),
                "matched_held_slot": sum(r[8] for r in band) / len(band),
                "matched_to_robot": sum(r[3] == "robot" for r in matched) / len(band),
                "matched_to_other_puck": sum(r[3] == "puck" and not r[2] for r in matched)
                / len(band),
                "puck_has_a_slot": sum(r[4] for r in band) / len(band),
                "puck_has_a_present_slot": sum(r[5] for r in band) / len(band),
                "present_what_distance_median": _median([r[6] for r in band if r[5]]),
                "present_but_what_beyond_alpha": sum(r[5] and not r[1] for r in band) / len(band),
                "puck_pixels_visible_median": _median([float(r[7]) for r in band]),
                "puck_pixels_visible_mean_when_unmatched": _mean(
                    [float(r[7]) for r in band if not r[1]]
                ),
            }
        )
    return out


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--encoder", type=Path, default=ROOT / "benchmarks/results/slots/slots.pt")
    p.add_argument("--n-objects", type=int, default=2)
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--steps", type=int, default=30)
    p.add_argument("--noise", type=float, default=0.3, help="std of the scripted action noise")
    p.add_argument("--alpha", type=float, default=0.3, help="eq. 7 what threshold")
    p.add_argument("--seed", type=int, default=7)
    p.add_argument(
        "--slot-permanence", type=int, default=0, help="SlotPermanence max_age (0: none)"
    )
    p.add_argument("--out", type=Path, default=OUT)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    make_slot_transform("slots", args.encoder)  # a clear error before anything runs
    env = make_smorl_env(
        args.n_objects,
        representation="slots",
        encoder=args.encoder,
        slot_presence="objects",
        max_episode_steps=args.steps,
        segmentation=True,
        slot_permanence=args.slot_permanence,
        permanence_alpha=args.alpha,
    )
    env.set_seed(args.seed)
    generator = torch.Generator().manual_seed(args.seed)
    rows = []
    with torch.no_grad():
        for _ in tqdm(range(args.episodes), desc="episodes"):
            rows += run_episode(env, args, generator)
    env.close()
    result = {
        "host": host_info(),
        "command": "python benchmarks/slot_matching.py " + " ".join(argv or sys.argv[1:]),
        "encoder": str(args.encoder),
        "n_objects": args.n_objects,
        "episodes": args.episodes,
        "steps": args.steps,
        "noise": args.noise,
        "alpha": args.alpha,
        "seed": args.seed,
        "slot_permanence": args.slot_permanence,
        "pairs": len(rows),
        "matched_overall": sum(r[1] for r in rows) / len(rows),
        "bands": summarise(rows),
    }
    for band in result["bands"]:
        tqdm.write(str(band))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    return result


if __name__ == "__main__":
    main()
