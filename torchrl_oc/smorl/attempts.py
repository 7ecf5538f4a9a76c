"""What each sub-goal attempt of SMORL's evaluation by composition does to every puck.

:class:`~torchrl_oc.smorl.SubgoalComposer` gives each puck a few H-step attempts in turn and
keeps the state at reset and after every attempt (``last_states``, ``last_prev_states``,
``last_trace``). :func:`attempt_stats` turns one such episode into one row per attempt: the goal
puck's distance before and after, whether it was solved or stalled, whether the gripper ended
at its box's edge, and every *other* puck that was solved when the attempt began, with how far
the attempt moved it and its speed at the end, so that a puck pushed away can be told from one
that drifted out of the threshold. :func:`summarize` reduces rows to shares and means.

Example (ground-truth slots, where sub-goal k is puck k)::

    evaluator(seed, ExplorationType.DETERMINISTIC)
    c = evaluator.composer
    rows = attempt_stats(c.last_trace, c.last_states, c.last_prev_states, 0.05, sim)
    print(summarize(rows, 0.05)["knocked_off_pucks"])
"""

from __future__ import annotations

import torch

from torchrl_oc.envs._rearrange_scene import PUCK_RADIUS, TABLE_CENTER

__all__ = ["at_rim", "attempt_stats", "common_point", "summarize"]


def attempt_stats(trace, states, prevs, threshold: float, sim) -> list[dict]:
    """One row per attempt (skipped visits left out) from a composer episode in ``sim``.

    Sub-goal k < N is puck k; with the authors' protocol sub-goal N is the arm (its start
    pose), whose rows have ``goal`` ``"arm"`` and no goal-puck figures. ``solved_others``: each
    other puck that was solved when the attempt began, with its distance to its goal, how far
    the attempt moved it and its speed (m/s) when the attempt ended: a knocked-off puck that
    moved and still moves was pushed; one that barely moved drifted out of the threshold.
    """
    hand_low = torch.as_tensor(sim.hand_low[:2], dtype=torch.float32)
    hand_high = torch.as_tensor(sim.hand_high[:2], dtype=torch.float32)
    rows = []
    for i, (goal, steps, skipped) in enumerate(trace):
        if skipped:
            continue
        before = states[i]["object_distance"].float()
        after = states[i + 1]["object_distance"].float()
        n = before.shape[0]
        pos_before = states[i]["objects", "position"].float()
        pos_after = states[i + 1]["objects", "position"].float()
        speed = (pos_after - prevs[i]["objects", "position"].float()).norm(dim=-1) / sim.dt
        moved_all = (pos_after - pos_before).norm(dim=-1)
        arm = states[i + 1]["slots", "where"][0, :2]
        others = torch.ones(n, dtype=torch.bool)
        is_arm = goal >= n
        if not is_arm:
            others[goal] = False
        knocked = (before < threshold) & (after >= threshold) & others
        at_edge = ((arm - hand_low).abs() < 5e-3) | ((arm - hand_high).abs() < 5e-3)
        solved_others = [
            {
                "puck": k,
                "distance": round(after[k].item(), 4),
                "moved": round(moved_all[k].item(), 4),
                "speed": round(speed[k].item(), 4),
                "knocked_off": bool(knocked[k]),
            }
            for k in range(n)
            if others[k] and before[k] < threshold
        ]
        row = {
            "order": len(rows),
            "goal": "arm" if is_arm else int(goal),
            "steps": steps,
            "arm_at_edge": bool(at_edge.any()),
            "others_change": (after - before)[others].mean().item() if others.any() else 0.0,
            "knocked_off": bool(knocked.any()),
            "solved_others": solved_others,
            "arm_end": [round(v, 4) for v in arm.tolist()],
        }
        if not is_arm:
            row.update(
                goal_before=before[goal].item(),
                goal_after=after[goal].item(),
                goal_solved=bool(after[goal] < threshold),
                stalled=bool(moved_all[goal] < 5e-3),
            )
        rows.append(row)
    return rows


def at_rim(pucks: torch.Tensor, sim) -> torch.Tensor:
    """``[N]`` bool: pucks within 1 cm of ``sim``'s rims (centre within radius + 1 cm of one)."""
    center = torch.as_tensor(TABLE_CENTER, dtype=torch.float32)
    half = torch.as_tensor(sim.rim_range, dtype=torch.float32)
    gap = half - (pucks[..., :2] - center).abs() - PUCK_RADIUS
    return (gap < 0.01).any(-1)


def _mean(values) -> float | None:
    values = list(values)
    return sum(values) / len(values) if values else None


def summarize(rows: list[dict], threshold: float) -> dict:
    """Shares and means over attempt rows; ``knocked_off_pucks`` tells pushes from drift."""
    puck_rows = [r for r in rows if r["goal"] != "arm"]
    solved = [p for r in rows for p in r["solved_others"]]
    knocked = [p for p in solved if p["knocked_off"]]
    kept = [p for p in solved if not p["knocked_off"]]
    return {
        "attempts": len(rows),
        "arm_attempts": len(rows) - len(puck_rows),
        "goal_before": _mean(r["goal_before"] for r in puck_rows),
        "goal_after": _mean(r["goal_after"] for r in puck_rows),
        "goal_solved": _mean(float(r["goal_solved"]) for r in puck_rows),
        "stalled": _mean(float(r["stalled"]) for r in puck_rows),
        "arm_at_edge": _mean(float(r["arm_at_edge"]) for r in rows),
        "others_change": _mean(r["others_change"] for r in rows),
        "knocked_off": _mean(float(r["knocked_off"]) for r in rows),
        "solved_others": len(solved),
        "knocked_off_pucks": {
            "count": len(knocked),
            "distance": _mean(p["distance"] for p in knocked),
            "moved": _mean(p["moved"] for p in knocked),
            "speed": _mean(p["speed"] for p in knocked),
            # moved under 1 cm in the attempt: it sat at the threshold's edge and drifted out
            "drifted": _mean(float(p["moved"] < 0.01) for p in knocked),
            # ended beyond twice the threshold: pushed well away
            "pushed_away": _mean(float(p["distance"] >= 2 * threshold) for p in knocked),
        },
        "kept_pucks": {
            "count": len(kept),
            "distance": _mean(p["distance"] for p in kept),
            "moved": _mean(p["moved"] for p in kept),
            "speed": _mean(p["speed"] for p in kept),
        },
    }


def common_point(xy: torch.Tensor, cell: float = 0.02) -> dict | None:
    """The ``cell``-sized square holding most of the points ``xy [n, 2]``: its mean and share.

    A collapsed policy leaves the gripper at one point whatever its goal; one that pursues its
    goals ends all over the table.

    Examples:
        >>> common_point(torch.tensor([[1.0, 0.5], [1.001, 0.5], [1.3, 0.8]]))
        {'cell': 0.02, 'xy': [1.0005, 0.5], 'share': 0.6667}
    """
    if xy.shape[0] == 0:
        return None
    cells, which, counts = torch.unique(
        torch.round(xy / cell).long(), dim=0, return_inverse=True, return_counts=True
    )
    mode = which == counts.argmax()
    return {
        "cell": cell,
        "xy": [round(v, 4) for v in xy[mode].mean(0).tolist()],
        "share": round(float(mode.float().mean()), 4),
    }
