"""Frames of MultiObjectRearrange(scene="textured") next to their segmentation and the plain scene.

The hard scene of object discovery (DINOSAUR, Seitzer et al. 2023,
https://arxiv.org/abs/2209.14860, is claimed to discover objects where pixel reconstruction
fails): textured floor and table, pucks of two colours, flat coloured patches, Fetch's own robot
colours and random light. With the same seed the textured env has the layouts and physics of the
plain one, so each column shows one state in both looks. Also measured: the share of pixels per
entity and the frames/s of random-policy collection in both looks, three env builds included
(one thread, a shared host).

Usage::

    python benchmarks/object_discovery_textured_frames.py

Writes ``benchmarks/results/object_discovery_textured_frames.png`` (rows: textured frame, its
segmentation, the plain frame) and ``object_discovery_textured_frames.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from torchrl_oc.utils.host import host_info
from torchrl_oc.utils.slot_data import collect_slot_frames

RESULTS = Path(__file__).resolve().parent / "results"


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--episodes", type=int, default=2, help="per puck count (2, 3, 4)")
    p.add_argument("--steps", type=int, default=20, help="frames per episode")
    p.add_argument("--seed", type=int, default=2, help="2: the benchmarks' held-out episodes")
    p.add_argument("--out", type=Path, default=RESULTS / "object_discovery_textured_frames.json")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    common = dict(episodes=args.episodes, steps=args.steps, seed=args.seed)
    looks, rates = {}, {}
    for scene in ("textured", "plain"):
        kw = {"camera_zoom": 1.25, "scene": scene}
        t0 = time.perf_counter()
        looks[scene] = collect_slot_frames((2, 3, 4), env_kwargs=kw, **common)
        rates[scene] = looks[scene].numel() / (time.perf_counter() - t0)
    tex, plain = looks["textured"], looks["plain"]
    seg, n = tex["segmentation"], tex["n_objects"][..., None, None]
    same_ids = bool(torch.equal(seg, plain["segmentation"]))
    shares = {
        "background": float((seg == 0).float().mean()),
        "robot": float((seg == n + 1).float().mean()),
        "per_puck": float(((seg >= 1) & (seg <= n)).float().sum() / (n.sum() * seg[0, 0].numel())),
    }  # fmt: skip

    import matplotlib
    from matplotlib.figure import Figure

    pal = np.array([matplotlib.colormaps["tab10"](i)[:3] for i in range(10)])
    e, t = tex.shape
    pick = [(i, (5 * i + 3) % t) for i in range(e)]
    fig = Figure(figsize=(1.6 * len(pick), 5.2))
    axes = fig.subplots(3, len(pick), squeeze=False)
    for j, (i, s) in enumerate(pick):
        ids = seg[i, s].numpy()
        panels = [
            (f"textured ({int(tex['n_objects'][i, 0])} pucks)", tex["pixels"][i, s].numpy()),
            ("true ids", pal[ids % 10] * (ids > 0)[..., None]),
            ("plain, same state", plain["pixels"][i, s].numpy()),
        ]
        for r, (title, image) in enumerate(panels):
            ax = axes[r, j]
            ax.imshow(image, interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            if j == 0 or r == 0:
                ax.set_title(title if r == 0 else "", fontsize=7)
            if j == 0:
                ax.set_ylabel(title if r else "frame", fontsize=7)
    fig.tight_layout()
    png = args.out.with_suffix(".png")
    fig.savefig(png, dpi=90)
    out = {
        "command": " ".join(
            ["python", f"benchmarks/{Path(__file__).name}", *(argv or sys.argv[1:])]
        ),
        "host": host_info(),
        "env": {"scene": "textured", "camera_zoom": 1.25, "image_size": 64, "seed": args.seed},
        "frames": tex.numel(),
        "segmentation_equals_plain": same_ids,
        "pixel_shares": shares,
        "collect_frames_per_s_with_env_builds": rates,
        "figure": png.name,
    }
    args.out.write_text(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    print(json.dumps(main(), indent=1))
