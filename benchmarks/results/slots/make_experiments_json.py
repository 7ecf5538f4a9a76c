"""Collect the slot pre-training experiments (config + held-out evaluations) into experiments.json.

Usage::

    python benchmarks/results/slots/make_experiments_json.py $RUNS/slots/e*

Each argument is a ``--logdir`` of ``examples/pretrain_slots.py`` (``config.json`` and
``progress.csv``); a run stopped before its ``--steps`` is marked ``"finished": false``. The
experiments already in ``experiments.json`` are kept unless a run of the same name is given
(their folders may be on an earlier machine).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from torchrl_oc.utils import ProgressLog

#: the options that describe an experiment (the rest are paths and logging)
KEYS = (
    "model", "decoder", "num_slots", "slot_dim", "hidden", "encoder_strides",
    "encoder_kernel_size", "decoder_hidden", "decoder_layers", "num_iterations", "batch_size",
    "lr", "warmup_steps", "steps", "sample_pixels", "fg_fraction", "grad_clip", "bf16", "precision",
    "camera_zoom", "robot_rgba", "image_size", "slot_init", "seed",
)  # fmt: skip


def main(argv=None) -> list[dict]:
    runs = [Path(p) for p in (sys.argv[1:] if argv is None else argv)]
    out = []
    for run in sorted(runs):
        if not (run / "config.json").is_file() or not (run / "progress.csv").is_file():
            continue
        config = json.loads((run / "config.json").read_text())
        rows = ProgressLog.read(run / "progress.csv")
        if not rows:
            continue
        best = max(rows, key=lambda r: r["fg_ari"])
        out.append({
            "name": run.name,
            "config": {k: config.get(k) for k in KEYS},
            "finished": rows[-1]["step"] >= config["steps"],
            "last": rows[-1],
            "best_fg_ari_row": best,
            "curve": [{k: r[k] for k in ("step", "fg_ari", "mbo", "puck_mse")} for r in rows],
        })  # fmt: skip
    path = Path(__file__).resolve().parent / "experiments.json"
    given = {e["name"] for e in out}
    if path.is_file():
        kept = [e for e in json.loads(path.read_text()) if e["name"] not in given]
        out = kept + out
    path.write_text(json.dumps(out, indent=2))
    for e in out:
        last = e["last"]
        print(
            f"{e['name']}: step {last['step']:.0f}, fg_ari {last['fg_ari']:.3f}, mbo "
            f"{last['mbo']:.3f}, puck_mse {last['puck_mse']:.4f}, {last['wall_time_s']:.0f} s"
        )
    return out


if __name__ == "__main__":
    main()
