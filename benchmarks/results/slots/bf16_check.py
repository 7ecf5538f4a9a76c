"""fp32 vs bf16 autocast on the committed config: step time and loss on the same batches.

Usage: python benchmarks/results/slots/bf16_check.py $RUNS/slots/data/z125/train.pt
Writes bf16_check.json next to this file. Times are of one thread, on a shared machine.
"""

import json
import platform
import sys
import time
from pathlib import Path

import torch

from torchrl_oc.slot_training import (
    SlotTrainConfig,
    background_image,
    build_slot_model,
    pixel_loss,
)
from torchrl_oc.utils.slot_data import frames_to_float, load_slot_frames

torch.set_num_threads(1)
tr, _ = load_slot_frames(sys.argv[1])
pix = tr["pixels"].reshape(-1, 64, 64, 3)
bg = background_image(pix)
out = {}
for bf16 in (False, True):
    cfg = SlotTrainConfig(
        decoder="mean_colour",
        sample_pixels=0,
        hidden=16,
        encoder_strides=(1, 1),
        batch_size=16,
        num_slots=8,
        precision="bf16" if bf16 else "fp32",
    )
    torch.manual_seed(0)
    m = build_slot_model(cfg, 64)
    opt = torch.optim.Adam(m.parameters(), 1e-3)
    g = torch.Generator().manual_seed(0)
    times, losses = [], []
    for _ in range(6):
        x = frames_to_float(pix[torch.randint(0, pix.shape[0], (16,), generator=g)])
        t0 = time.perf_counter()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            loss = pixel_loss(m, x, bg, cfg, g)
        opt.zero_grad()
        loss.backward()
        opt.step()
        times.append(time.perf_counter() - t0)
        losses.append(float(loss.detach()))
    out["bf16" if bf16 else "fp32"] = {"step_s_median": sorted(times[1:])[2], "losses": losses}
out["processor"] = platform.processor() or platform.machine()
(Path(__file__).resolve().parent / "bf16_check.json").write_text(json.dumps(out, indent=1))
print(json.dumps(out, indent=1))
