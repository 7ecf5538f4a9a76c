"""A soft target update without torchrl 0.14's per-call tensordict rebuilding."""

from __future__ import annotations

import torch
from torchrl.objectives import SoftUpdate

__all__ = ["FlatSoftUpdate"]


class FlatSoftUpdate(SoftUpdate):
    """torchrl's :class:`~torchrl.objectives.SoftUpdate`, as one ``torch._foreach_lerp_`` over
    cached lists of the parameter tensors: the same in-place update, bit for bit.

    Polyak averaging of target networks (Lillicrap et al. 2016, https://arxiv.org/abs/1509.02971):
    ``target <- eps * target + (1 - eps) * online`` (``eps = 1 - tau``). torchrl 0.14's
    ``SoftUpdate.step`` rebuilds ``.data`` tensordicts of the source and target parameters at
    every call before the one ``_foreach_lerp_`` per network that does the work, and that
    rebuild costs many times the lerp; the DDPG of the CAI agents and SMORL's SAC call it after
    every update. The lists hold the parameters' own tensors, which optimisers and
    ``load_state_dict`` update in place, so they stay valid; they are built at the first
    :meth:`step`. Construct it as ``SoftUpdate`` (``eps=`` or ``tau=``).

    Examples:
        >>> import torch
        >>> from torchrl.modules import MLP, ValueOperator
        >>> from torchrl.objectives import DDPGLoss
        >>> from tensordict.nn import TensorDictModule
        >>> actor = TensorDictModule(MLP(in_features=3, out_features=2), ["observation"], ["action"])
        >>> critic = ValueOperator(MLP(in_features=5, out_features=1), ["observation", "action"])
        >>> loss = DDPGLoss(actor, critic, delay_actor=True, delay_value=True)
        >>> updater = FlatSoftUpdate(loss, eps=0.95)
        >>> with torch.no_grad():
        ...     _ = [p.add_(1.0) for p in loss.actor_network_params.values(True, True)]
        >>> before = loss.target_actor_network_params.clone()
        >>> updater.step()
        >>> online = loss.actor_network_params
        >>> key = list(online.keys(True, True))[0]
        >>> expected = 0.95 * before[key] + 0.05 * online[key]
        >>> bool(torch.allclose(loss.target_actor_network_params[key], expected))
        True
    """

    _leaves: tuple[list[torch.Tensor], list[torch.Tensor]] | None = None

    def step(self) -> None:
        if self._leaves is None:
            sources, targets = [], []
            for key, params in self._sources.items():
                target = self._targets.get(f"target_{key}")
                for name in params.keys(True, True):
                    sources.append(params.get(name).data)
                    targets.append(target.get(name).data)
            self._leaves = (targets, sources)
        torch._foreach_lerp_(*self._leaves, 1 - self.eps)
