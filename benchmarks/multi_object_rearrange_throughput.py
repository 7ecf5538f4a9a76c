"""Throughput of MultiObjectRearrange (frames per second, one process) and a picture of its views.

Measures the auto-resetting loop ``env.step_and_maybe_reset`` with uniform random actions for
state-only, 64x64 pixels (with the goal image), pixels + segmentation, and state-only with
counterfactual control labels, at several numbers of pucks; each figure is the median of ``--repeats`` runs of ``--steps`` steps. The machine is
shared, so the 1-minute load average is recorded next to each figure.

Also saves ``benchmarks/results/multi_object_rearrange_goal.png``: for one reset at 64x64 and at
256x256, the observed image, the goal image, a rendering after teleporting the pucks to their
goals (same arm pose), and the segmentation.

Command (writes ``benchmarks/results/multi_object_rearrange_throughput.json`` and the PNG)::

    .venv/bin/python benchmarks/multi_object_rearrange_throughput.py
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from torchrl_oc.envs.multi_object_rearrange import MultiObjectRearrangeEnv  # noqa: E402
from torchrl_oc.utils.host import host_info

_RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")
_CONFIGS = {
    "state": {},
    "pixels": {"from_pixels": True},
    "pixels+segmentation": {"from_pixels": True, "segmentation": True},
    "state+control_labels": {"control_labels": True},
}


def _fps(env: MultiObjectRearrangeEnv, steps: int) -> tuple[float, float | None]:
    """Frames per second, and the fraction of (step, puck) pairs with control (or None)."""
    td = env.reset()
    for _ in range(5):  # warm-up (creates the renderer)
        td["action"] = env.action_spec.rand()
        _, td = env.step_and_maybe_reset(td)
    controlled = 0
    start = time.perf_counter()
    for _ in range(steps):
        td["action"] = env.action_spec.rand()
        data, td = env.step_and_maybe_reset(td)
        if env.control_labels:
            controlled += int(data["next", "control"].sum())
    fps = steps / (time.perf_counter() - start)
    return fps, (controlled / (steps * env.n_objects) if env.control_labels else None)


def _picture(path: str, n_objects: int, seed: int) -> None:
    fig, axes = plt.subplots(2, 4, figsize=(12, 6.4))
    for row, size in enumerate((64, 256)):
        env = MultiObjectRearrangeEnv(
            n_objects,
            from_pixels=True,
            segmentation=True,
            image_size=size,
            goal_hide_arm=False,
        )
        env.set_seed(seed)
        td = env.reset()
        state = env.sim.get_state()
        env.sim.set_object_xy(td["desired_goal"].numpy())
        teleported, _ = env._get_renderer().render(env.sim.data)
        env.sim.set_state(state)
        same = np.array_equal(teleported, td["goal_pixels"].numpy())
        panels = [
            (td["pixels"], "observed (start)"),
            (td["goal_pixels"], "goal_pixels"),
            (teleported, f"pucks teleported to goals\n(identical: {same})"),
            (td["segmentation"], "segmentation ids"),
        ]
        for ax, (img, title) in zip(axes[row], panels):
            if img.ndim == 2:
                ax.imshow(img, cmap="tab10", vmin=0, vmax=9, interpolation="nearest")
            else:
                ax.imshow(np.asarray(img), interpolation="nearest")
            ax.set_title(f"{title} ({size}px)", fontsize=9)
            ax.set_xticks([])
            ax.set_yticks([])
        env.close()
    fig.suptitle(
        f"MultiObjectRearrange, {n_objects} pucks, top camera (robot at the top, +x down, "
        "+y right); goal rendered with the arm visible"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", type=int, nargs="+", default=[1, 2, 4])
    parser.add_argument("--steps", type=int, default=500)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--image-size", type=int, default=64)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--no-picture", action="store_true")
    parser.add_argument(
        "--out", default=os.path.join(_RESULTS, "multi_object_rearrange_throughput.json")
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)

    rows = []
    for n_objects in args.objects:
        for name, kwargs in _CONFIGS.items():
            env = MultiObjectRearrangeEnv(n_objects, image_size=args.image_size, **kwargs)
            env.set_seed(0)
            measured = [_fps(env, args.steps) for _ in range(args.repeats)]
            runs = [fps for fps, _ in measured]
            env.close()
            rows.append(
                {
                    "n_objects": n_objects,
                    "config": name,
                    "image_size": args.image_size if "from_pixels" in kwargs else None,
                    "goal_pixels": "from_pixels" in kwargs,
                    "steps": args.steps,
                    "frames_per_s_median": statistics.median(runs),
                    "frames_per_s_runs": runs,
                    "load_average_1min": os.getloadavg()[0],
                }
            )
            if measured[0][1] is not None:
                rows[-1]["control_fraction_random_policy"] = statistics.mean(c for _, c in measured)
            print(
                f"n_objects={n_objects} {name:22s} {statistics.median(runs):7.1f} frames/s "
                f"(load {os.getloadavg()[0]:.1f})"
            )
    result = {
        "host": host_info(),
        "command": "python "
        + " ".join(["benchmarks/multi_object_rearrange_throughput.py"] + sys.argv[1:]),
        "torch": torch.__version__,
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "torch_threads": args.threads,
        "mujoco_gl": os.environ.get("MUJOCO_GL"),
        "loop": "step_and_maybe_reset, uniform random actions, one process",
        "throughput": rows,
    }
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(result, f, indent=2)
    if not args.no_picture:
        _picture(os.path.join(_RESULTS, "multi_object_rearrange_goal.png"), 4, seed=1)


if __name__ == "__main__":
    main()
