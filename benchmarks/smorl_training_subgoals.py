"""How well a SMORL run solves its own training sub-goals, from the replay buffer of a checkpoint.

Each training episode of ``examples/smorl.py --policy attention`` pursues one imagined goal
slot (the arm or one puck) for H steps. The stored transitions keep the episode's original goal
and the env reward (eq. 7), so the buffer shows, in collection order, the distance of the goal
object to its goal at the first and the last step of every episode, separately for arm goals
(reaching) and puck goals (pushing)::

    python benchmarks/smorl_training_subgoals.py $RUNS/smorl/gt_attention_3obj/seed0

Writes ``training_subgoals.json`` into the run directory: per block of ``--block`` episodes the
mean start / final distance and the share solved (final distance < the run's solved
threshold), for arm and puck goals; for puck goals also the arm's own distance to the goal
position and to the puck after the first and the last step (the arm to the goal near 0: the
policy reaches for the goal spot instead of pushing the puck there; the arm to the puck near 0:
it goes to the puck), and the 2 cm square where most puck-goal episodes leave the arm, with
their share (a policy that parks the arm at one point whatever the goal has collapsed); with
ground-truth slots also the share of steps that end with a puck's centre more than 1 cm beyond
a rim's face (pushed through it, ``benchmarks/multi_object_rearrange_rims.py``). A
buffer that has wrapped around holds the last ``--buffer-size`` transitions; they are put back
in collection order from its writer's cursor, and the episode numbers count from the first
episode kept.

Ground-truth slots tell the arm by its one-hot ``what`` (id 0). Learned slots
(``--representation slots``) have a colour as ``what``: the arm's slots are those within the
run's ``--alpha`` of the robot colour its encoder checkpoint was trained with (``robot_rgba``),
and distances are in ``where`` units (image coordinates, spread included).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch
from tensordict import TensorDict

from torchrl_oc.envs._rearrange_scene import TABLE_CENTER, TABLE_HALF_EXTENT
from torchrl_oc.smorl.attempts import common_point
from torchrl_oc.smorl.config import WORKSPACES
from torchrl_oc.utils.host import host_info


def rim_range(config: dict) -> torch.Tensor:
    """The half extents of the run's rims (``examples/smorl.py --workspace``)."""
    rims = WORKSPACES[config.get("workspace", "table")]["rim_range"]
    return torch.as_tensor(TABLE_HALF_EXTENT if rims is None else rims, dtype=torch.float32)


def arm_test(config: dict):
    """``what [..., D] -> bool [...]``: whether a slot (or goal) is the arm's."""
    if config["representation"] == "gt":
        return lambda what: what.argmax(-1) == 0
    from torchrl_oc.modules import load_slot_model

    _, meta = load_slot_model(config["encoder"])
    rgba = meta.get("robot_rgba")
    if rgba is None:
        sys.exit(f"The encoder {config['encoder']} records no robot_rgba: the arm cannot be told.")
    robot = torch.tensor(rgba[:3], dtype=torch.float32)
    alpha = float(config["alpha"])
    return lambda what: (what.float() - robot).norm(dim=-1) < alpha


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--block", type=int, default=250)
    args = parser.parse_args()
    config = json.loads((args.run_dir / "config.json").read_text())
    if config["policy"] != "attention":
        sys.exit("Only SMORL (attention) runs train on sub-goals.")
    horizon = int(config["horizon"]) or (20 if config["mode"] == "rearrange" else 15)
    threshold = float(config["solved_threshold"])
    state = torch.load(args.run_dir / "checkpoint" / "state.pt", weights_only=False)
    steps = int(state["run"]["env_steps"])
    buffer_dir = args.run_dir / "checkpoint" / "replay_buffer"
    storage = TensorDict.load_memmap(buffer_dir / "storage")
    size = storage.shape[0]
    first_episode = 0
    if steps > size:
        # a full circular buffer: its writer's cursor is the oldest transition kept
        writer = buffer_dir / "writer" / "metadata.json"
        cursor = json.loads(writer.read_text())["cursor"] if writer.exists() else None
        if cursor is None or size % horizon or cursor % horizon or cursor != steps % size:
            sys.exit("The buffer has wrapped around and its writer's cursor is not on record.")
        storage = torch.cat([storage[cursor:], storage[:cursor]])
        first_episode = (steps - size) // horizon
    n = min(steps, size) // horizon * horizon
    data = storage[:n]
    reward = data["next", "reward"].reshape(-1, horizon)
    start, final = -reward[:, 0], -reward[:, -1]
    slots = data["next", "slots"]
    is_arm_what = arm_test(config)
    is_arm = is_arm_what(data["goal", "what"]).reshape(-1, horizon)[:, 0]
    # the arm's own distance to the goal position: in puck-goal episodes it tells whether the
    # policy pushes or just reaches for the goal spot
    arm = is_arm_what(slots["what"]) & slots["present"]  # [n, K]
    arm = arm & (arm.cumsum(-1) == 1)  # one arm slot per step
    arm_xy = (slots["where"][..., :2] * arm[..., None]).sum(-2)  # [n, 2]
    goal_xy = data["goal", "where"][..., :2]
    arm_to_goal = (arm_xy - goal_xy).norm(dim=-1).reshape(-1, horizon)
    # the goal object: the present slot nearest the goal's what (eq. 7's match)
    what_dist = (slots["what"] - data["goal", "what"][..., None, :]).norm(dim=-1)
    what_dist = what_dist.masked_fill(~slots["present"], float("inf"))
    target = torch.nn.functional.one_hot(what_dist.argmin(-1), slots.shape[-1]).bool()
    target_xy = (slots["where"][..., :2] * target[..., None]).sum(-2)
    arm_to_object = (arm_xy - target_xy).norm(dim=-1).reshape(-1, horizon)
    arm_end = arm_xy.reshape(-1, horizon, 2)[:, -1]
    through_rim = None
    if config["representation"] == "gt":  # puck centres more than 1 cm beyond a rim's face
        pucks = slots["present"] & ~is_arm_what(slots["what"])
        beyond = (slots["where"][..., :2] - torch.as_tensor(TABLE_CENTER)).abs() - rim_range(config)
        through_rim = ((beyond.amax(-1) > 0.01) & pucks).any(-1).reshape(-1, horizon)
    blocks = []
    for lo in range(0, reward.shape[0], args.block):
        sl = slice(lo, lo + args.block)
        row = {
            "episodes": [first_episode + lo, first_episode + min(lo + args.block, reward.shape[0])]
        }
        if through_rim is not None:
            row["steps_with_a_puck_through_a_rim"] = round(float(through_rim[sl].float().mean()), 4)
        for name, mask in (("arm", is_arm[sl]), ("puck", ~is_arm[sl])):
            s, f = start[sl][mask], final[sl][mask]
            row[name] = {
                "n": int(mask.sum()),
                "start_distance": round(float(s.mean()), 4) if mask.any() else None,
                "final_distance": round(float(f.mean()), 4) if mask.any() else None,
                "solved": round(float((f < threshold).float().mean()), 3) if mask.any() else None,
            }
            if name == "puck" and mask.any():
                row[name]["arm_to_goal_first"] = round(float(arm_to_goal[sl][mask, 0].mean()), 4)
                row[name]["arm_to_goal_final"] = round(float(arm_to_goal[sl][mask, -1].mean()), 4)
                row[name]["arm_to_puck_first"] = round(float(arm_to_object[sl][mask, 0].mean()), 4)
                row[name]["arm_to_puck_final"] = round(float(arm_to_object[sl][mask, -1].mean()), 4)
                row[name]["most_common_arm_end"] = common_point(arm_end[sl][mask])
        blocks.append(row)
        print(json.dumps(row), flush=True)
    out = {
        "command": "python benchmarks/smorl_training_subgoals.py " + " ".join(sys.argv[1:]),
        "host": host_info(),
        "horizon": horizon,
        "solved_threshold": threshold,
        "env_steps": steps,
        "blocks": blocks,
    }
    (args.run_dir / "training_subgoals.json").write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
