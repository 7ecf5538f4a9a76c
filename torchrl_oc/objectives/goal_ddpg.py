"""DDPG for goal-conditioned tasks with HER: torchrl's DDPGLoss plus target clipping and an
action penalty, the two changes of the HER reference implementation."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from torchrl.objectives import DDPGLoss, ValueEstimators
from torchrl.objectives.value import TD0Estimator

__all__ = ["ClippedTD0Estimator", "GoalDDPGLoss"]


class ClippedTD0Estimator(TD0Estimator):
    """TD(0) target ``r + gamma * Q'(s', pi'(s'))`` clamped to ``[low, high]``.

    HER's DDPG (Andrychowicz et al. 2017, https://arxiv.org/abs/1707.01495) clips the target to
    ``[-1 / (1 - gamma), 0]``, the range of returns of a ``{-1, 0}`` reward.

    Args:
        clip (tuple of two floats): ``(low, high)``.
        **kwargs: the arguments of :class:`torchrl.objectives.value.TD0Estimator`.
    """

    def __init__(self, *, clip: tuple[float, float], **kwargs) -> None:
        super().__init__(**kwargs)
        low, high = clip
        if not low < high:
            raise ValueError(f"clip must be (low, high) with low < high, got {clip}.")
        self.clip = (float(low), float(high))

    def value_estimate(self, tensordict, *args, **kwargs) -> torch.Tensor:
        return super().value_estimate(tensordict, *args, **kwargs).clamp(*self.clip)


class GoalDDPGLoss(DDPGLoss):
    """:class:`torchrl.objectives.DDPGLoss` with HER's target clipping and action L2 penalty.

    The DDPG of HER (Andrychowicz et al., "Hindsight Experience Replay", NeurIPS 2017,
    https://arxiv.org/abs/1707.01495), as used by the CAI agents (Seitzer, Schölkopf & Martius
    2021, https://arxiv.org/abs/2106.03443): the critic's TD(0) target is clipped to
    ``target_clip`` (reference ``[-1/(1-gamma), 0]``), and the actor loss gains
    ``action_l2 * mean((pi(s) / action_scale)^2)`` (reference 1.0), which keeps the
    ``tanh`` actor away from saturation. Everything else is torchrl's loss (keys, target networks,
    prioritized weights). Call :meth:`make_value_estimator` with ``gamma`` as usual.

    Buffers of the networks (e.g. the input normalisers of
    :class:`~torchrl_oc.modules.goal_networks.GoalConditionedMLP`) are copied from the online to
    the target networks at every forward: torchrl's :class:`~torchrl.objectives.SoftUpdate`
    averages parameters only, so without this the target networks keep the buffers they had when
    the loss was built (for a running normaliser: mean 0, std 1) and compute targets on
    unnormalised inputs.

    Args:
        actor_network (TensorDictModule): writes ``"action"``.
        value_network (TensorDictModule): writes ``"state_action_value"``.

    Keyword Args:
        action_l2 (float): weight of the action penalty. Defaults to 1.0.
        action_scale (float): the action bound the actions are divided by. Defaults to 1.0.
        target_clip (tuple of two floats, optional): ``(low, high)`` of the target; ``None``
            keeps torchrl's unclipped target. Defaults to ``None``.
        **kwargs: the other arguments of :class:`~torchrl.objectives.DDPGLoss`
            (``delay_actor``, ``delay_value``, ``loss_function`` ...).

    Returns (forward):
        TensorDict: ``loss_actor`` (the penalty included), ``loss_value``, ``loss_action_l2``
        (the penalty alone, detached) and torchrl's metadata.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> from torch import nn
        >>> from torchrl.modules import MLP, ValueOperator
        >>> actor = TensorDictModule(nn.Sequential(MLP(in_features=3, out_features=2), nn.Tanh()),
        ...                          in_keys=["observation"], out_keys=["action"])
        >>> critic = ValueOperator(MLP(in_features=5, out_features=1),
        ...                        in_keys=["observation", "action"])
        >>> loss = GoalDDPGLoss(actor, critic, delay_actor=True, target_clip=(-50.0, 0.0))
        >>> loss.make_value_estimator(gamma=0.98)
        >>> batch = TensorDict({
        ...     "observation": torch.randn(8, 3), "action": torch.rand(8, 2),
        ...     "next": {"observation": torch.randn(8, 3), "reward": -torch.ones(8, 1),
        ...              "done": torch.zeros(8, 1, dtype=torch.bool),
        ...              "terminated": torch.zeros(8, 1, dtype=torch.bool)}}, [8])
        >>> out = loss(batch)
        >>> (out["loss_actor"] + out["loss_value"]).backward()
        >>> bool((out["target_value"] <= 0).all() and (out["target_value"] >= -50).all())
        True
    """

    def __init__(
        self,
        actor_network: TensorDictModule,
        value_network: TensorDictModule,
        *,
        action_l2: float = 1.0,
        action_scale: float = 1.0,
        target_clip: tuple[float, float] | None = None,
        **kwargs,
    ) -> None:
        if not action_l2 >= 0:
            raise ValueError(f"action_l2 must be >= 0, got {action_l2!r}.")
        if not action_scale > 0:
            raise ValueError(f"action_scale must be > 0, got {action_scale!r}.")
        self.action_l2 = float(action_l2)
        self.action_scale = float(action_scale)
        self.target_clip = None if target_clip is None else tuple(target_clip)
        super().__init__(actor_network, value_network, **kwargs)

    def make_value_estimator(self, value_type: ValueEstimators = None, **hyperparams) -> None:
        super().make_value_estimator(value_type, **hyperparams)
        if self.target_clip is None:
            return
        estimator = self._value_estimator
        if type(estimator) is not TD0Estimator:
            raise ValueError(
                f"target_clip needs the TD(0) estimator, got {type(estimator).__name__}; use "
                "value_type=ValueEstimators.TD0 (the default) or target_clip=None."
            )
        clipped = ClippedTD0Estimator(
            clip=self.target_clip,
            gamma=float(estimator.gamma),
            value_network=self.actor_critic,
            shifted=estimator.shifted,
            average_rewards=estimator.average_rewards,
            differentiable=estimator.differentiable,
        )
        clipped.set_keys(
            value=self.tensor_keys.state_action_value,
            reward=self.tensor_keys.reward,
            done=self.tensor_keys.done,
            terminated=self.tensor_keys.terminated,
        )
        self._value_estimator = clipped

    @torch.no_grad()
    def sync_target_buffers(self) -> None:
        """Copy the online networks' buffers (not parameters) into the target networks."""
        for name in ("actor_network", "value_network"):
            target = getattr(self, f"target_{name}_params", None)
            if target is None:
                continue
            online = getattr(self, f"{name}_params")
            for key, value in online.items(True, True):
                if not isinstance(value, torch.nn.Parameter):
                    target.get(key).copy_(value)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        self.sync_target_buffers()
        return super().forward(tensordict)

    def loss_actor(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict]:
        """``-Q(s, pi(s))`` (torchrl's) plus the action penalty, from one actor pass.

        torchrl 0.14's ``DDPGLoss.loss_actor`` does not hand back the action it computes, so
        adding the penalty on top of it would run the actor a second time (forward and
        backward). This is that method (its ``_cached_detached_value_params``,
        ``_reduce_loss`` and ``_clear_weakrefs``, kept in this one place) with the penalty read
        from the same action: the same loss and gradients with a quarter fewer network passes
        per update (``tests/objectives/test_goal_ddpg.py`` compares them).
        """
        if self.action_l2 == 0:
            return super().loss_actor(tensordict)
        weights = self._maybe_get_priority_weight(tensordict)
        td = tensordict.select(*self.actor_in_keys, *self.value_exclusive_keys, strict=False)
        td = td.detach()
        with self.actor_network_params.to_module(self.actor_network, preserve_module_state=False):
            td = self.actor_network(td)
        action = td.get(self.actor_network.out_keys[0])
        with self._cached_detached_value_params.to_module(
            self.value_network, preserve_module_state=False
        ):
            td = self.value_network(td)
        loss_actor = -td.get(self.tensor_keys.state_action_value).squeeze(-1)
        loss_actor = self._reduce_loss(loss_actor, tensordict=tensordict, weights=weights)
        penalty = self.action_l2 * (action / self.action_scale).pow(2).mean()
        self._clear_weakrefs(
            tensordict,
            loss_actor,
            "value_network_params",
            "target_value_network_params",
            "target_actor_network_params",
            "actor_network_params",
        )
        return loss_actor + penalty, {"loss_action_l2": penalty.detach()}
