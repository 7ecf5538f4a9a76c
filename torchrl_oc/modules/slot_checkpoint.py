"""Save and load slot models as self-describing local checkpoint files.

A checkpoint holds the model's class name, the keyword arguments of its ``build`` classmethod
(``model.build_kwargs``, set by ``build``), its ``state_dict`` and free-form metadata (the
training config, evaluation numbers). :func:`load_slot_model` rebuilds the model from it, so a
checkpoint is all that :class:`~torchrl_oc.transforms.SlotEncoderTransform` and the visual SMORL
runs need. There are no hub downloads: every file is local.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch
from torch import nn

__all__ = ["SLOT_MODELS", "load_slot_model", "register_slot_model", "save_slot_model"]

FORMAT = "torchrl_oc.slot_model.v1"

SLOT_MODELS: dict[str, type[nn.Module]] = {}
"""Model classes a checkpoint may name, by class name (see :func:`register_slot_model`)."""


def register_slot_model(cls: type[nn.Module]) -> type[nn.Module]:
    """Let checkpoints name ``cls``; it needs a ``build`` classmethod. Usable as a decorator."""
    if not callable(getattr(cls, "build", None)):
        raise TypeError(f"{cls.__name__} has no build classmethod to rebuild it from a checkpoint.")
    SLOT_MODELS[cls.__name__] = cls
    return cls


def save_slot_model(path: str | os.PathLike, model: nn.Module, **metadata: Any) -> Path:
    """Write ``model`` to ``path`` (atomically: a crash leaves no half-written file).

    Args:
        path (path-like): the file to write; its folder is created.
        model (nn.Module): a registered slot model built by its ``build`` classmethod.

    Keyword Args:
        **metadata: anything ``torch.save`` can store (config, metrics); returned by
            :func:`load_slot_model`.

    Returns:
        Path: ``path``.

    Examples:
        >>> import tempfile, torch
        >>> from torchrl_oc.modules import SlotAutoencoder, load_slot_model, save_slot_model
        >>> model = SlotAutoencoder.build(32, num_slots=4, slot_dim=16, hidden=16)
        >>> path = save_slot_model(tempfile.mkdtemp() + "/slots.pt", model, steps=0)
        >>> loaded, meta = load_slot_model(path)
        >>> meta["steps"], loaded.build_kwargs == model.build_kwargs
        (0, True)
    """
    name = type(model).__name__
    if SLOT_MODELS.get(name) is not type(model):
        raise TypeError(
            f"{name} is not a registered slot model ({sorted(SLOT_MODELS)}); decorate its class "
            "with torchrl_oc.modules.register_slot_model."
        )
    build_kwargs = getattr(model, "build_kwargs", None)
    if not isinstance(build_kwargs, dict):
        raise ValueError(
            f"this {name} has no build_kwargs; build it with {name}.build(...) so that a "
            "checkpoint can rebuild it."
        )
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": FORMAT,
        "model": name,
        "build_kwargs": build_kwargs,
        "state_dict": model.state_dict(),
        "metadata": metadata,
    }
    tmp = path.with_name(path.name + ".tmp")
    torch.save(payload, tmp)
    tmp.replace(path)
    return path


def load_slot_model(
    path: str | os.PathLike, *, map_location: str | torch.device = "cpu"
) -> tuple[nn.Module, dict[str, Any]]:
    """Rebuild the model saved by :func:`save_slot_model`.

    Args:
        path (path-like): a checkpoint file.

    Keyword Args:
        map_location: where to load the tensors. Defaults to ``"cpu"``.

    Returns:
        (nn.Module, dict): the model, in eval mode, and the saved metadata plus
        ``"model"`` (the class name) and ``"build_kwargs"``.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no slot-model checkpoint at {path}")
    payload = torch.load(path, map_location=map_location, weights_only=False)
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise ValueError(
            f"{path} is not a slot-model checkpoint of format {FORMAT!r}; write it with "
            "torchrl_oc.modules.save_slot_model."
        )
    name = payload["model"]
    if name not in SLOT_MODELS:
        raise ValueError(
            f"{path} holds a {name}, which is not a registered slot model ({sorted(SLOT_MODELS)})."
        )
    model = SLOT_MODELS[name].build(**payload["build_kwargs"])
    try:
        model.load_state_dict(payload["state_dict"])
    except RuntimeError as err:
        raise ValueError(
            f"{path}: its weights do not fit {name}.build(**{payload['build_kwargs']}): {err}"
        ) from err
    model.eval()
    meta = dict(payload["metadata"], model=name, build_kwargs=payload["build_kwargs"])
    return model, meta
