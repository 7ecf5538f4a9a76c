"""Offline training of the CAI transition model: minibatch Adam on a TensorDict of transitions.

Causal action influence (Seitzer, Schölkopf & Martius 2021, https://arxiv.org/abs/2106.03443)
scores states with a learned density ``p(s'_j | s, a)``; :func:`fit_transition_model` fits that
model by maximum likelihood through its
:class:`~torchrl_oc.objectives.transition.TransitionModelLoss`, with the reference optimiser
settings (Adam, lr 8e-4, betas (0.9, 0.9), batch 500), an optional cosine learning-rate decay
and optional early stopping on a validation set (restoring the best weights).
"""

from __future__ import annotations

import copy
import math
from typing import Literal

import torch
from tensordict import TensorDictBase
from torchrl.objectives.common import LossModule
from tqdm.auto import tqdm

__all__ = ["fit_transition_model"]

_SCHEDULES = ("cosine", "constant")


def _validation_nll(loss_module: LossModule, data: TensorDictBase, chunk: int) -> float:
    was_training = loss_module.training
    loss_module.eval()
    total, count = 0.0, 0
    with torch.no_grad():
        for start in range(0, data.shape[0], chunk):
            part = data[start : start + chunk]
            total += float(loss_module(part)["loss_transition"]) * part.shape[0]
            count += part.shape[0]
    loss_module.train(was_training)
    return total / count


def fit_transition_model(
    loss_module: LossModule,
    data: TensorDictBase,
    *,
    epochs: int,
    batch_size: int = 500,
    lr: float = 8e-4,
    betas: tuple[float, float] = (0.9, 0.9),
    weight_decay: float = 0.0,
    lr_schedule: Literal["cosine", "constant"] = "cosine",
    validation_data: TensorDictBase | None = None,
    seed: int = 0,
    progress: bool = False,
    desc: str = "train",
    restore_best: bool = False,
    patience: int | None = None,
) -> dict:
    """Train the transition model inside ``loss_module`` on a TensorDict of transitions.

    Fits the density behind causal action influence (CAI; Seitzer, Schölkopf & Martius,
    "Causal Influence Detection for Improving Efficiency in Reinforcement Learning",
    NeurIPS 2021, https://arxiv.org/abs/2106.03443) by minimising the loss module's
    ``loss_transition`` (e.g. :class:`~torchrl_oc.objectives.transition.TransitionModelLoss`,
    the Gaussian NLL) over all of its parameters with Adam (decoupled weight decay, i.e.
    :class:`torch.optim.AdamW`, which is exactly Adam when ``weight_decay=0``).

    ``data`` (any batch shape) is flattened to ``[N]`` transitions; each epoch visits
    ``max(1, N // batch_size)`` minibatches drawn without replacement from a permutation of a
    ``torch.Generator`` seeded with ``seed`` (the last incomplete batch is dropped), so the same
    seed and the same initial weights give the same trained model. With ``lr_schedule="cosine"``
    the learning rate decays from ``lr`` to 0 over all steps (the NLL of near-deterministic
    targets oscillates at a constant rate, and the last iterate is the one that is used).

    With ``validation_data`` the validation NLL (model in eval mode) is recorded after every
    epoch; ``restore_best=True`` loads the weights (and normalisation statistics) of the epoch
    with the lowest validation NLL at the end, and ``patience`` stops training after that many
    epochs without improvement. The cosine schedule is always laid out over ``epochs``.

    The loss module is put in train mode while training and left in **eval mode** on return.

    Args:
        loss_module (LossModule): a loss returning ``"loss_transition"`` (its parameters, the
            model's, are trained).
        data (TensorDictBase): transitions with the keys the loss reads, any batch shape.

    Keyword Args:
        epochs (int): passes over ``data`` (at least 1).
        batch_size (int): minibatch size; capped at the number of transitions. Defaults to 500.
        lr (float): (peak) learning rate. Defaults to 8e-4.
        betas (tuple of two floats): Adam betas. Defaults to ``(0.9, 0.9)`` (CAI reference).
        weight_decay (float): decoupled weight decay. Defaults to 0.
        lr_schedule (str): ``"cosine"`` (decay to 0, default) or ``"constant"``.
        validation_data (TensorDictBase, optional): held-out transitions (any batch shape) to
            compute the validation NLL on after each epoch. Carve it from the training episodes,
            not from a test split.
        seed (int): seed of the minibatch shuffling. Defaults to 0.
        progress (bool): show a tqdm bar with the running NLL. Defaults to ``False``.
        desc (str): the bar's label. Defaults to ``"train"``.
        restore_best (bool): restore the best-validation weights at the end (needs
            ``validation_data``). Defaults to ``False``.
        patience (int, optional): early stopping after this many epochs without a better
            validation NLL (needs ``validation_data``). Defaults to ``None`` (never stop early).

    Returns:
        dict: the training history: ``steps`` (gradient steps taken), ``epochs_run``,
        ``train_nll_per_epoch`` (mean minibatch loss of each epoch), ``final_train_nll``; with
        ``validation_data`` also ``validation_nll_per_epoch``, ``best_epoch`` (0-based),
        ``best_validation_nll`` and ``restored_best`` (bool).

    Raises:
        ValueError: on empty ``data`` / ``validation_data``, ``epochs < 1``, ``batch_size < 1``,
            an unknown ``lr_schedule``, or ``restore_best`` / ``patience`` without
            ``validation_data``.

    Examples:
        >>> from torchrl_oc.cai.datasets import make_slide1d_detection_data
        >>> from torchrl_oc.modules.transition_model import GaussianTransitionModel
        >>> from torchrl_oc.objectives.transition import TransitionModelLoss
        >>> data = make_slide1d_detection_data(num_episodes=20, batch_size=20)
        >>> model = GaussianTransitionModel(4, 1, 1, num_cells=32, depth=2, min_var=1e-4)
        >>> loss_fn = TransitionModelLoss(model, target_scale=10.0)
        >>> history = fit_transition_model(
        ...     loss_fn, data[:16], epochs=5, batch_size=100, validation_data=data[16:]
        ... )
        >>> history["steps"], len(history["validation_nll_per_epoch"]), model.training
        (20, 5, False)
        >>> history["train_nll_per_epoch"][-1] < history["train_nll_per_epoch"][0]
        True
    """
    if not isinstance(data, TensorDictBase):
        raise TypeError(f"data must be a TensorDict of transitions, got {type(data)}.")
    if isinstance(epochs, bool) or not isinstance(epochs, int) or epochs < 1:
        raise ValueError(f"epochs must be an int >= 1, got {epochs!r}.")
    if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
        raise ValueError(f"batch_size must be an int >= 1, got {batch_size!r}.")
    if lr_schedule not in _SCHEDULES:
        raise ValueError(f"lr_schedule must be one of {_SCHEDULES}, got {lr_schedule!r}.")
    if validation_data is None and (restore_best or patience is not None):
        raise ValueError(
            "restore_best and patience select weights by the validation NLL: pass "
            "validation_data (e.g. episodes carved from the training data)."
        )
    if patience is not None and (not isinstance(patience, int) or patience < 1):
        raise ValueError(f"patience must be an int >= 1 or None, got {patience!r}.")
    if data.batch_size.numel() == 0:
        raise ValueError("data holds no transitions (empty batch): collect some first.")
    flat = data.reshape(-1)
    n = flat.shape[0]
    val_flat = None
    if validation_data is not None:
        if validation_data.batch_size.numel() == 0:
            raise ValueError("validation_data holds no transitions: pass None or some data.")
        val_flat = validation_data.reshape(-1)
    batch_size = min(batch_size, n)
    steps_per_epoch = max(1, n // batch_size)
    total = steps_per_epoch * epochs

    optim = torch.optim.AdamW(
        loss_module.parameters(), lr=lr, betas=tuple(betas), weight_decay=weight_decay
    )
    if lr_schedule == "cosine":
        schedule = torch.optim.lr_scheduler.LambdaLR(
            optim, lambda step: 0.5 * (1.0 + math.cos(math.pi * min(step, total) / total))
        )
    else:
        schedule = None
    generator = torch.Generator().manual_seed(seed)

    train_nll: list[float] = []
    val_nll: list[float] = []
    best_state, best_epoch, best_val, since_best = None, -1, math.inf, 0
    steps = 0
    loss_module.train()
    bar = tqdm(range(epochs), desc=desc, disable=not progress)
    for epoch in bar:
        perm = torch.randperm(n, generator=generator)
        epoch_loss = torch.zeros(())
        for i in range(steps_per_epoch):
            batch = flat[perm[i * batch_size : (i + 1) * batch_size]]
            loss = loss_module(batch)["loss_transition"]
            optim.zero_grad(set_to_none=True)
            loss.backward()
            optim.step()
            if schedule is not None:
                schedule.step()
            epoch_loss += loss.detach()
            steps += 1
        train_nll.append(float(epoch_loss) / steps_per_epoch)
        postfix = {"nll": f"{train_nll[-1]:.3f}"}
        if val_flat is not None:
            val_nll.append(_validation_nll(loss_module, val_flat, chunk=max(batch_size, 4096)))
            postfix["val_nll"] = f"{val_nll[-1]:.3f}"
            if val_nll[-1] < best_val:
                best_val, best_epoch, since_best = val_nll[-1], epoch, 0
                if restore_best:
                    best_state = copy.deepcopy(loss_module.state_dict())
            else:
                since_best += 1
        bar.set_postfix(postfix)
        if patience is not None and since_best >= patience:
            break
    bar.close()
    restored = False
    if restore_best and best_state is not None and best_epoch != len(train_nll) - 1:
        loss_module.load_state_dict(best_state)
        restored = True
    loss_module.eval()

    history = {
        "steps": steps,
        "epochs_run": len(train_nll),
        "train_nll_per_epoch": train_nll,
        "final_train_nll": train_nll[-1],
    }
    if val_flat is not None:
        history.update(
            validation_nll_per_epoch=val_nll,
            best_epoch=best_epoch,
            best_validation_nll=best_val,
            restored_best=restored,
        )
    return history
