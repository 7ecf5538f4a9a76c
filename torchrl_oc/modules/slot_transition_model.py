"""A Gaussian transition model over a set of entities: each one's change from all of them.

Causal action influence (Seitzer, Schölkopf & Martius 2021, https://arxiv.org/abs/2106.03443)
needs ``p(s'_j | s, a)`` for every entity j. With learned slots the entities are a set (of
varying size: objects can be absent), so instead of one MLP on a concatenated state (as
:class:`~torchrl_oc.modules.transition_model.GaussianTransitionModel`) this model shares
slot-wise MLPs across entities and lets each entity attend over the others, with pairwise
interaction terms as in interaction networks (Battaglia et al. 2016,
https://arxiv.org/abs/1612.00222) and attention as in Slot Attention / transformers.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import nn
from torchrl.modules import MLP

__all__ = ["SlotTransitionModel"]


class SlotTransitionModel(TensorDictModuleBase):
    """Diagonal Gaussians over each entity's state change, from all entities and the action.

    The set model of ``p(s'_j | s, a)`` for causal action influence
    (https://arxiv.org/abs/2106.03443) on per-object entities
    (:class:`~torchrl_oc.transforms.SlotEntities`). It reads the flat entity observation
    ``[*B, N * E]`` (:func:`~torchrl_oc.transforms.slot_entities.entity_observation`: per
    entity ``E`` features, the first being the presence 0/1) and the action ``[*B, A]``:

    1. slot-wise encoder ``h_i = MLP([x_i, a])`` (``depth`` layers of ``num_cells``);
    2. attention over the present entities (and itself): pair features
       ``p_ij = MLP(act(W_q [h_i, x_i] + W_k [h_j, x_j] + b))`` (``pair_depth`` layers), a logit and a value from each
       (``[l_ij, v_ij] = W p_ij``), ``m_i = sum_j softmax_j(l_ij) v_ij``;
    3. slot-wise decoder ``MLP([h_i, m_i, a])`` -> mean and raw variance, the variance
       ``softplus(.) + min_var`` clamped to ``[min_var, max_var]`` (as
       :class:`~torchrl_oc.modules.transition_model.GaussianTransitionModel`).

    It writes ``loc`` and ``scale`` ``[*B, N, target_dim]`` (absent entities get predictions
    too; the loss, :class:`~torchrl_oc.objectives.SlotTransitionLoss`, masks them). All
    weights are shared across entities, so the model does not depend on the order of the
    entities (permutation equivariant) and takes any N.

    **CAI on every entity.** :meth:`entity_models` returns ``{"entity<j>": view}``, one
    single-entity model per position, for :class:`~torchrl_oc.cai.scorer.CAIScorer`'s dict of
    models: every entity is scored from the same candidate actions, and the views share one
    set-model call per chunk of states (a view called with the very tensors the previous view
    got reuses its output; do not modify the inputs in place between the views' calls).

    Inputs are not normalised: entity features (``where`` in ``[-1, 1]``, colours in
    ``[0, 1]``, the flags) and actions are already of order one.

    Args:
        num_entities (int): N, for the flat observation's size (``observation_dim = N * E``).
        entity_dim (int): E, features per entity, presence first.
        action_dim (int): A.
        target_dim (int): D, the size of each entity's predicted change.

    Keyword Args:
        num_cells (int): hidden width. Defaults to 128.
        depth (int): hidden layers of the encoder and of the decoder. Defaults to 2.
        pair_depth (int): layers of the pair features (1: ``p_ij`` only; each more adds a
            ``num_cells`` linear layer and activation on every pair). Defaults to 2.
        activation_class (type[nn.Module]): defaults to ``nn.ReLU``.
        min_var (float): variance floor. Defaults to 1e-8.
        max_var (float): variance ceiling. Defaults to 200.
        observation_key (NestedKey): defaults to ``"entity_observation"``.
        action_key (NestedKey): defaults to ``"action"``.
        out_keys (sequence of two NestedKey): mean and standard deviation. Defaults to
            ``("loc", "scale")``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> model = SlotTransitionModel(4, 5, 2, 2, num_cells=16, depth=1)
        >>> obs = torch.randn(8, 4, 5)
        >>> obs[..., 0] = (torch.rand(8, 4) > 0.3).float()  # presence
        >>> td = TensorDict({"entity_observation": obs.reshape(8, 20),
        ...                  "action": torch.rand(8, 2)}, [8])
        >>> model(td)["loc"].shape
        torch.Size([8, 4, 2])
        >>> perm = torch.tensor([2, 0, 3, 1])  # the same entities in another order
        >>> loc, _ = model.loc_scale(obs[:, perm].reshape(8, 20), td["action"])
        >>> torch.allclose(loc, td["loc"][:, perm], atol=1e-6)
        True
    """

    def __init__(
        self,
        num_entities: int,
        entity_dim: int,
        action_dim: int,
        target_dim: int,
        *,
        num_cells: int = 128,
        depth: int = 2,
        pair_depth: int = 2,
        activation_class: type[nn.Module] = nn.ReLU,
        min_var: float = 1e-8,
        max_var: float = 200.0,
        observation_key: NestedKey = "entity_observation",
        action_key: NestedKey = "action",
        out_keys: Sequence[NestedKey] = ("loc", "scale"),
    ) -> None:
        super().__init__()
        for name, value in (
            ("num_entities", num_entities),
            ("entity_dim", entity_dim),
            ("action_dim", action_dim),
            ("target_dim", target_dim),
            ("num_cells", num_cells),
            ("depth", depth),
            ("pair_depth", pair_depth),
        ):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}.")
        if not 0.0 < min_var < max_var:
            raise ValueError(f"Need 0 < min_var < max_var, got {min_var}, {max_var}.")
        out_keys = list(out_keys)
        if len(out_keys) != 2:
            raise ValueError(f"out_keys must name two entries (mean, std), got {out_keys}.")
        self.num_entities, self.entity_dim = num_entities, entity_dim
        self.observation_dim = num_entities * entity_dim
        self.action_dim, self.target_dim = action_dim, target_dim
        self.min_var, self.max_var = float(min_var), float(max_var)
        self.observation_key, self.action_key = observation_key, action_key
        self.in_keys = [observation_key, action_key]
        self.out_keys = out_keys
        h = num_cells
        self.encoder = MLP(
            in_features=entity_dim + action_dim,
            out_features=h,
            depth=depth - 1,
            num_cells=h,
            activation_class=activation_class,
            activate_last_layer=True,
        )
        # pair features read the entities' encodings and their raw features (relative
        # positions are then one linear step away)
        self.query = nn.Linear(h + entity_dim, h)
        self.key = nn.Linear(h + entity_dim, h, bias=False)
        self.act = activation_class()
        pair_layers = []
        for _ in range(pair_depth - 1):
            pair_layers += [nn.Linear(h, h), activation_class()]
        self.pair_mlp = nn.Sequential(*pair_layers)
        self.message = nn.Linear(h, h + 1)  # value and attention logit
        self.decoder = MLP(
            in_features=2 * h + action_dim,
            out_features=2 * target_dim,
            depth=depth,
            num_cells=h,
            activation_class=activation_class,
        )
        self._cache: tuple | None = None

    def loc_scale(
        self, observation: torch.Tensor, action: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and standard deviation ``[*B, N, target_dim]`` of every entity's change.

        Args:
            observation (torch.Tensor): ``[*B, N * E]``.
            action (torch.Tensor): ``[*B, A]`` (leading dims broadcast with the observation's).
        """
        n, e = self.num_entities, self.entity_dim
        if observation.shape[-1:] != (n * e,):
            raise ValueError(
                f"Observation last dim is {tuple(observation.shape[-1:])}, but this model was "
                f"built for {n} entities of {e} features ({n * e}); pass SlotEntities' "
                "entity_observation with the same num_entities and state features."
            )
        if action.shape[-1:] != (self.action_dim,):
            raise ValueError(
                f"Action last dim is {tuple(action.shape[-1:])}, expected {self.action_dim}."
            )
        try:
            batch = torch.broadcast_shapes(observation.shape[:-1], action.shape[:-1])
        except RuntimeError as err:
            raise ValueError(
                f"Observation batch shape {tuple(observation.shape[:-1])} and action batch "
                f"shape {tuple(action.shape[:-1])} do not broadcast."
            ) from err
        dtype = self.query.weight.dtype
        x = observation.to(dtype).expand(*batch, n * e).reshape(-1, n, e)
        a = action.to(dtype).expand(*batch, self.action_dim).reshape(-1, 1, self.action_dim)
        a = a.expand(-1, n, -1)
        present = x[..., 0] > 0.5  # [M, N]
        hid = self.encoder(torch.cat((x, a), -1))  # [M, N, H]
        hx = torch.cat((hid, x), -1)
        pair = self.act(self.query(hx).unsqueeze(-2) + self.key(hx).unsqueeze(-3))
        pair = self.pair_mlp(pair)  # [M, N, N, H]
        # [l_ij, v_ij] = W p_ij + b, and sum_j softmax_j(l_ij) v_ij = W_v (sum_j w_ij p_ij) + b_v:
        # the value rows are applied once per entity, not once per pair
        w_v, w_l = self.message.weight[:-1], self.message.weight[-1]
        logit = pair @ w_l + self.message.bias[-1]  # [M, N, N]
        eye = torch.eye(n, dtype=torch.bool, device=x.device)
        allowed = present.unsqueeze(-2) | eye  # attend to present entities and to itself
        logit = logit.masked_fill(~allowed, float("-inf"))
        weight = torch.softmax(logit, dim=-1)
        agg = F.linear(weight.unsqueeze(-2) @ pair, w_v, self.message.bias[:-1]).squeeze(-2)
        out = self.decoder(torch.cat((hid, agg, a), -1))
        out = out.to(torch.promote_types(out.dtype, torch.float32))
        loc, raw_var = out.chunk(2, dim=-1)
        var = (F.softplus(raw_var) + self.min_var).clamp(self.min_var, self.max_var)
        shape = (*batch, n, self.target_dim)
        return loc.reshape(shape), var.sqrt().reshape(shape)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write ``loc`` and ``scale`` ``[*B, N, target_dim]`` into ``tensordict``."""
        loc, scale = self.loc_scale(
            tensordict.get(self.observation_key), tensordict.get(self.action_key)
        )
        tensordict.set(self.out_keys[0], loc)
        tensordict.set(self.out_keys[1], scale)
        return tensordict

    def _cached_loc_scale(self, observation: torch.Tensor, action: torch.Tensor):
        cache = self._cache
        if cache is not None and cache[0] is observation and cache[1] is action:
            return cache[2], cache[3]
        loc, scale = self.loc_scale(observation, action)
        self._cache = (observation, action, loc, scale)
        return loc, scale

    def clear_cache(self) -> None:
        """Drop the inputs and outputs kept for the entity views."""
        self._cache = None

    def entity_models(self, names: Sequence[str] | None = None) -> dict[str, _EntityView]:
        """One single-entity model per entity position, for ``CAIScorer({...})``.

        Args:
            names (sequence of str, optional): one name per entity. Defaults to
                ``entity0 .. entity<N-1>`` (scores at ``("cai", "entity<j>")``).

        Examples:
            >>> import torch
            >>> from tensordict import TensorDict
            >>> from torchrl.data import Bounded
            >>> from torchrl_oc.cai.scorer import CAIScorer
            >>> model = SlotTransitionModel(3, 4, 2, 2, num_cells=16, depth=1)
            >>> scorer = CAIScorer(model.entity_models(), Bounded(-1.0, 1.0, (2,)),
            ...                    num_samples=8, seed=0, observation_key="entity_observation")
            >>> td = scorer(TensorDict({"entity_observation": torch.rand(5, 12)}, [5]))
            >>> td["cai", "entity2"].shape
            torch.Size([5, 1])
        """
        names = (
            list(names) if names is not None else [f"entity{j}" for j in range(self.num_entities)]
        )
        if len(names) != self.num_entities or len(set(names)) != len(names):
            raise ValueError(
                f"names must be {self.num_entities} distinct names (one per entity), got {names}."
            )
        return {name: _EntityView(self, j) for j, name in enumerate(names)}

    def extra_repr(self) -> str:
        return (
            f"num_entities={self.num_entities}, entity_dim={self.entity_dim}, "
            f"action_dim={self.action_dim}, target_dim={self.target_dim}"
        )


class _EntityView(TensorDictModuleBase):
    """Entity ``index`` of a :class:`SlotTransitionModel`, as a single-entity model."""

    def __init__(self, model: SlotTransitionModel, index: int) -> None:
        super().__init__()
        self.model = model
        self.index = index
        self.observation_dim = model.observation_dim
        self.action_dim = model.action_dim
        self.target_dim = model.target_dim
        self.observation_key, self.action_key = model.observation_key, model.action_key
        self.in_keys = list(model.in_keys)
        self.out_keys = list(model.out_keys)

    def loc_scale(self, observation: torch.Tensor, action: torch.Tensor):
        loc, scale = self.model._cached_loc_scale(observation, action)
        return loc[..., self.index, :], scale[..., self.index, :]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        loc, scale = self.model.loc_scale(
            tensordict.get(self.observation_key), tensordict.get(self.action_key)
        )
        tensordict.set(self.out_keys[0], loc[..., self.index, :])
        tensordict.set(self.out_keys[1], scale[..., self.index, :])
        return tensordict

    def extra_repr(self) -> str:
        return f"index={self.index}"
