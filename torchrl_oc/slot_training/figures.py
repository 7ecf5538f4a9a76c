"""A PNG of a slot model's masks and reconstructions next to the true segmentation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict

from torchrl_oc.modules import SlotAutoencoder
from torchrl_oc.slot_training.evaluation import slot_masks
from torchrl_oc.utils.slot_data import frames_to_float

__all__ = ["save_slot_figure"]


def _palette(k: int) -> np.ndarray:
    import matplotlib

    return np.array([matplotlib.colormaps["tab10"](i % 10)[:3] for i in range(k)])


@torch.no_grad()
def save_slot_figure(
    path: str | Path, model: SlotAutoencoder, frames: TensorDict, *, num: int = 6, seed: int = 0
) -> Path:
    """PNG of ``num`` frames: input, reconstruction, true segmentation, argmax slot masks and
    each slot's mask times the input (one row per slot)."""
    from matplotlib.figure import Figure  # no pyplot: no backend is chosen or changed

    flat = frames.reshape(-1)
    pick = torch.linspace(0, flat.shape[0] - 1, num).long()
    sub = flat[pick]
    images = frames_to_float(sub["pixels"])
    was_training = model.training
    model.eval()
    try:
        masks, recon = slot_masks(model, images, seed=seed)
    finally:
        model.train(was_training)
    k = masks.shape[1]
    pal = _palette(max(k, 6))
    rows = 4 + k
    fig = Figure(figsize=(1.4 * num, 1.4 * rows))
    axes = fig.subplots(rows, num, squeeze=False)
    seg = sub["segmentation"].long().numpy()
    for j in range(num):
        img = images[j].permute(1, 2, 0).numpy()
        panels = [
            ("input", img),
            ("recon", recon[j].clamp(0, 1).permute(1, 2, 0).numpy()),
            ("true ids", pal[seg[j] % len(pal)] * (seg[j] > 0)[..., None]),
            ("slots", pal[masks[j].argmax(0).numpy()]),
        ]
        panels += [(f"slot {i}", img * masks[j, i].numpy()[..., None]) for i in range(k)]
        for i, (title, panel) in enumerate(panels):
            ax = axes[i, j]
            ax.imshow(np.clip(panel, 0, 1), interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            if j == 0:
                ax.set_ylabel(title, fontsize=7)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    return path
