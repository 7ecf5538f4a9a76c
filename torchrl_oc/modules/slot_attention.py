"""Slot Attention: iterative competitive attention that binds a set of inputs to K slots.

Locatello et al., "Object-Centric Learning with Slot Attention", NeurIPS 2020,
https://arxiv.org/abs/2006.15055. The same module is the grouping step of DINOSAUR
(https://arxiv.org/abs/2209.14860) and, initialised from the previous frame's slots, of SAVi and
VideoSAUR (https://arxiv.org/abs/2306.04829).
"""

from __future__ import annotations

import math
from typing import Literal

import torch
from torch import nn

__all__ = ["SlotAttention"]


def _positive_int(name: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be a positive int, got {value!r}.")
    return value


class SlotAttention(nn.Module):
    """Slot Attention (Locatello et al. 2020, https://arxiv.org/abs/2006.15055).

    Each of ``num_iterations`` rounds normalises the slots (LayerNorm), computes attention logits
    ``q(slots) k(inputs)^T / sqrt(dim)``, takes the softmax **over slots** (slots compete for each
    input), renormalises the attention over the inputs (plus ``eps``) to a weighted mean of
    ``v(inputs)``, and updates each slot with a ``GRUCell`` followed by a residual MLP on the
    LayerNorm-ed slot. Inputs are LayerNorm-ed once. The module is equivariant to permutations of
    the initial slots and invariant to permutations of the inputs.

    Initial slots are sampled from a learned diagonal Gaussian ``N(mu, sigma^2)`` shared by all
    slots, so the number of slots can change at inference (``num_slots=``); or they are passed in
    (``slots=``), e.g. the previous frame's slots in a recurrent video model. With
    ``init="learned"`` they are K learned queries instead (BO-QSA: Jia, Liu & Huang, "Improving
    Object-centric Learning with Query Optimization", ICLR 2023, https://arxiv.org/abs/2210.08990):
    the same K every time, so the grouping does not depend on an initial draw; in training the
    last iteration starts from ``slots.detach() + queries - queries.detach()`` (their
    straight-through bi-level update), so the queries learn from that iteration only.

    Args:
        num_slots (int): default number of slots K when they are sampled.
        dim (int): slot size D (also the size of queries, keys and values).
        input_dim (int, optional): size of the last dim of the inputs. Defaults to ``dim``.

    Keyword Args:
        num_iterations (int): attention rounds. Defaults to 3 (the paper's; 1-2 suffice when the
            slots are initialised from the previous frame).
        mlp_hidden_dim (int, optional): hidden width of the residual MLP. Defaults to ``2 * dim``
            (128 for the paper's ``dim=64``).
        eps (float): added to the attention before the mean over inputs. Defaults to 1e-8.
        init (str): ``"gaussian"`` (sampled initial slots, the paper's) or ``"learned"``
            (``num_slots`` learned queries, BO-QSA). Defaults to ``"gaussian"``.
        init_std (float, optional): start of the initial slots' learned spread: with a value,
            ``mu`` starts at 0 and ``sigma`` at ``init_std`` (the DINOSAUR / VideoSAUR code,
            ``dim ** -0.5``), and learned queries start as ``N(0, init_std^2)``. Defaults to
            xavier-uniform ``mu`` and ``log sigma`` (so ``sigma`` near 1), as Locatello et al.
        gru_state (str): the GRU's hidden state: ``"raw"``, the slots as they were (Locatello et
            al.), or ``"normed"``, the LayerNorm-ed slots that also make the queries (the
            DINOSAUR / VideoSAUR code, martius-lab/videosaur ``modules/groupers.py``). Defaults
            to ``"raw"``.

    :meth:`build` with ``style="videosaur"`` sets the authors' DINOSAUR / VideoSAUR module
    settings at once: MLP width ``4 * dim``, ``init_std = dim ** -0.5`` and ``gru_state="normed"``.

    Examples:
        >>> import torch
        >>> sa = SlotAttention(num_slots=4, dim=16, input_dim=8)
        >>> inputs = torch.randn(2, 3, 50, 8)  # [*B, N, input_dim], any leading batch shape
        >>> slots, attention = sa(inputs)
        >>> slots.shape, attention.shape  # [*B, K, D] and [*B, K, N]
        (torch.Size([2, 3, 4, 16]), torch.Size([2, 3, 4, 50]))
        >>> bool(torch.allclose(attention.sum(-2), torch.ones(2, 3, 50)))  # softmax over slots
        True
        >>> sa(inputs, num_slots=7)[0].shape  # another number of slots at inference
        torch.Size([2, 3, 7, 16])
        >>> sa(inputs[:, 1:], slots=slots[:, :2])[0].shape  # recurrent use: pass the slots
        torch.Size([2, 2, 4, 16])
        >>> bo = SlotAttention(num_slots=4, dim=16, input_dim=8, init="learned")
        >>> bool(torch.equal(bo.sample_slots((2,))[0], bo.sample_slots((2,))[1]))  # no draw
        True
        >>> authors = SlotAttention.build(4, 16, input_dim=8, style="videosaur")
        >>> authors.mlp[0].out_features, authors.gru_state, round(authors.slots_log_sigma.exp()[0, 0, 0].item(), 3)
        (64, 'normed', 0.25)
    """

    STYLES = ("locatello", "videosaur")
    """The module settings :meth:`build` knows."""

    @classmethod
    def build(
        cls,
        num_slots: int,
        dim: int,
        input_dim: int | None = None,
        *,
        style: str = "locatello",
        **kwargs,
    ) -> SlotAttention:
        """Slot Attention with the settings of ``style``, ``kwargs`` on top.

        Args:
            num_slots, dim, input_dim: as the constructor.

        Keyword Args:
            style (str): ``"locatello"`` (the constructor's defaults, Locatello et al. 2020) or
                ``"videosaur"`` (the DINOSAUR / VideoSAUR release, martius-lab/videosaur
                ``modules/groupers.py`` and ``initializers.py``: MLP width ``4 * dim``,
                initial slots ``N(0, dim^-1)`` with learned mean and spread, GRU state the
                LayerNorm-ed slots). Defaults to ``"locatello"``.
            **kwargs: any constructor keyword, e.g. ``num_iterations``.
        """
        if style not in cls.STYLES:
            raise ValueError(
                f"unknown Slot Attention style {style!r}; choose one of {list(cls.STYLES)}."
            )
        if style == "videosaur":
            kwargs.setdefault("mlp_hidden_dim", 4 * dim)
            kwargs.setdefault("init_std", dim**-0.5)
            kwargs.setdefault("gru_state", "normed")
        return cls(num_slots, dim, input_dim, **kwargs)

    def __init__(
        self,
        num_slots: int,
        dim: int,
        input_dim: int | None = None,
        *,
        num_iterations: int = 3,
        mlp_hidden_dim: int | None = None,
        eps: float = 1e-8,
        init: Literal["gaussian", "learned"] = "gaussian",
        init_std: float | None = None,
        gru_state: Literal["raw", "normed"] = "raw",
    ) -> None:
        super().__init__()
        if init not in ("gaussian", "learned"):
            raise ValueError(f"init must be 'gaussian' or 'learned', got {init!r}.")
        if gru_state not in ("raw", "normed"):
            raise ValueError(f"gru_state must be 'raw' or 'normed', got {gru_state!r}.")
        if init_std is not None and not (
            isinstance(init_std, (int, float)) and not isinstance(init_std, bool) and init_std > 0
        ):
            raise ValueError(f"init_std must be a positive float or None, got {init_std!r}.")
        self.init = init
        self.gru_state = gru_state
        self.num_slots = _positive_int("num_slots", num_slots)
        self.dim = _positive_int("dim", dim)
        self.input_dim = _positive_int("input_dim", dim if input_dim is None else input_dim)
        self.num_iterations = _positive_int("num_iterations", num_iterations)
        hidden = _positive_int(
            "mlp_hidden_dim", 2 * dim if mlp_hidden_dim is None else mlp_hidden_dim
        )
        if not (isinstance(eps, (int, float)) and eps > 0):
            raise ValueError(f"eps must be a positive float, got {eps!r}.")
        self.eps = float(eps)
        self.scale = dim**-0.5

        self.slots_mu = nn.Parameter(torch.empty(1, 1, dim))
        self.slots_log_sigma = nn.Parameter(torch.empty(1, 1, dim))
        if init_std is None:
            nn.init.xavier_uniform_(self.slots_mu)
            nn.init.xavier_uniform_(self.slots_log_sigma)
        else:
            nn.init.zeros_(self.slots_mu)
            nn.init.constant_(self.slots_log_sigma, math.log(init_std))
        if init == "learned":
            self.slots_init = nn.Parameter(torch.empty(1, self.num_slots, dim))
            if init_std is None:
                nn.init.xavier_uniform_(self.slots_init)
            else:
                nn.init.normal_(self.slots_init, std=init_std)

        self.norm_inputs = nn.LayerNorm(self.input_dim)
        self.norm_slots = nn.LayerNorm(dim)
        self.norm_mlp = nn.LayerNorm(dim)
        self.to_q = nn.Linear(dim, dim, bias=False)
        self.to_k = nn.Linear(self.input_dim, dim, bias=False)
        self.to_v = nn.Linear(self.input_dim, dim, bias=False)
        self.gru = nn.GRUCell(dim, dim)
        self.mlp = nn.Sequential(nn.Linear(dim, hidden), nn.ReLU(), nn.Linear(hidden, dim))

    def sample_slots(
        self,
        batch_shape: tuple[int, ...] | torch.Size = (),
        num_slots: int | None = None,
        *,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """Draw initial slots ``[*batch_shape, K, dim]`` from the learned Gaussian.

        With ``init="learned"`` it returns the learned queries (no draw; K is fixed).

        Args:
            batch_shape (tuple of int): leading batch shape. Defaults to ``()``.
            num_slots (int, optional): K. Defaults to the constructor's ``num_slots``.

        Keyword Args:
            generator (torch.Generator, optional): for reproducible draws (on the parameters'
                device).

        Returns:
            torch.Tensor: ``[*batch_shape, K, dim]``, differentiable in ``mu`` and ``sigma``.
        """
        k = self.num_slots if num_slots is None else _positive_int("num_slots", num_slots)
        if self.init == "learned":
            if k != self.num_slots:
                raise ValueError(
                    f"num_slots={k}: this SlotAttention has {self.num_slots} learned initial "
                    "slots (init='learned'), so their number is fixed; build it with "
                    "init='gaussian' to change the number of slots at inference."
                )
            return self.slots_init.reshape(k, self.dim).expand(*batch_shape, k, self.dim)
        mu = self.slots_mu
        noise = torch.randn(
            (*batch_shape, k, self.dim), generator=generator, device=mu.device, dtype=mu.dtype
        )
        return mu.reshape(self.dim) + self.slots_log_sigma.exp().reshape(self.dim) * noise

    def forward(
        self,
        inputs: torch.Tensor,
        slots: torch.Tensor | None = None,
        *,
        num_slots: int | None = None,
        generator: torch.Generator | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Group ``inputs`` into slots.

        Args:
            inputs (torch.Tensor): ``[*B, N, input_dim]`` feature tokens.
            slots (torch.Tensor, optional): initial slots ``[*B, K, dim]`` (leading dims
                broadcast against ``*B``). Sampled from the learned Gaussian when omitted.

        Keyword Args:
            num_slots (int, optional): K for sampled slots (only without ``slots``). Defaults to
                the constructor's ``num_slots``.
            generator (torch.Generator, optional): for reproducible sampled slots.

        Returns:
            tuple[torch.Tensor, torch.Tensor]: the slots ``[*B, K, dim]`` after the last
            iteration, and that iteration's attention ``[*B, K, N]`` (softmax over slots, so it
            sums to one over K for every input).
        """
        if inputs.ndim < 2 or inputs.shape[-1] != self.input_dim or inputs.shape[-2] < 1:
            raise ValueError(
                f"inputs must be [*B, N, input_dim] with N >= 1 and input_dim={self.input_dim}, "
                f"got shape {tuple(inputs.shape)}. Flatten feature maps to tokens first, or "
                "build SlotAttention with the matching input_dim."
            )
        batch = inputs.shape[:-2]
        queries_init = None
        if slots is None:
            slots = self.sample_slots(batch, num_slots, generator=generator)
            if self.init == "learned":
                queries_init = slots
        else:
            if num_slots is not None:
                raise ValueError(
                    "Pass either slots (initial slots) or num_slots (to sample K slots), not both."
                )
            if slots.ndim < 2 or slots.shape[-1] != self.dim or slots.shape[-2] < 1:
                raise ValueError(
                    f"slots must be [*B, K, dim] with K >= 1 and dim={self.dim}, got shape "
                    f"{tuple(slots.shape)}."
                )
            try:
                batch = torch.broadcast_shapes(batch, slots.shape[:-2])
            except RuntimeError as err:
                raise ValueError(
                    f"Batch shape of slots {tuple(slots.shape[:-2])} does not broadcast with the "
                    f"inputs' {tuple(inputs.shape[:-2])}."
                ) from err
            inputs = inputs.expand(*batch, *inputs.shape[-2:])
            slots = slots.expand(*batch, *slots.shape[-2:])
        num_inputs, k = inputs.shape[-2], slots.shape[-2]
        inputs = self.norm_inputs(inputs.reshape(-1, num_inputs, self.input_dim))
        keys = self.to_k(inputs) * self.scale  # [M, N, D]
        values = self.to_v(inputs)  # [M, N, D]
        slots = slots.reshape(-1, k, self.dim)
        attention = None
        if queries_init is not None:
            queries_init = queries_init.reshape(-1, k, self.dim)
        for i in range(self.num_iterations):
            if queries_init is not None and self.training and i == self.num_iterations - 1:
                # BO-QSA: gradients of the last iteration reach the queries straight through
                slots = slots.detach() + queries_init - queries_init.detach()
            normed = self.norm_slots(slots)
            previous = normed if self.gru_state == "normed" else slots
            queries = self.to_q(normed)  # [M, K, D]
            logits = torch.einsum("mkd,mnd->mkn", queries, keys)
            attention = logits.softmax(dim=-2)  # over slots
            weights = attention + self.eps
            weights = weights / weights.sum(dim=-1, keepdim=True)  # mean over inputs
            updates = torch.einsum("mkn,mnd->mkd", weights, values)
            slots = self.gru(updates.reshape(-1, self.dim), previous.reshape(-1, self.dim)).reshape(
                -1, k, self.dim
            )
            slots = slots + self.mlp(self.norm_mlp(slots))
        return slots.reshape(*batch, k, self.dim), attention.reshape(*batch, k, num_inputs)
