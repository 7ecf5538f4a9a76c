"""Scripted policies that interact with the object, for CAI evaluation data.

A random policy almost never touches the object in the Fetch tasks, so a detection data set made
only of random episodes has vanishingly few positive (in-control) steps.
:class:`FetchPickAndPlacePolicy` is a noisy scripted reach-and-grasp controller (move above the
object, descend, close, lift and carry towards the goal) that produces many interactions:
pushes, grasps that slip, lifts and carries.

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from torchrl_oc.cai.scripted_policies import FetchPickAndPlacePolicy
    >>> policy = FetchPickAndPlacePolicy(noise_std=0.0, random_prob=0.0)
    >>> obs = torch.zeros(2, 25)
    >>> obs[:, 3:6] = torch.tensor([0.1, 0.0, 0.0])  # object 10 cm away along x
    >>> td = policy(TensorDict(observation=obs, desired_goal=torch.zeros(2, 3), batch_size=[2]))
    >>> td["action"][0]  # move towards a point 5 cm above it, fingers open
    tensor([1.0000, 0.0000, 0.7500, 1.0000])
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

__all__ = ["FetchPickAndPlacePolicy"]


class FetchPickAndPlacePolicy(TensorDictModuleBase):
    """Noisy scripted pick-and-place controller for the Fetch observation layout.

    Stateless: the phase is read off each observation (any batch shape)::

        not above the object (xy distance > align_tol) -> go to object + hover_height, open
        above it, fingers open                         -> descend onto the object, open
        at the object's height, fingers open           -> close the fingers
        fingers closed around the object               -> carry to the goal, closed
        step_count >= retreat_step (if set)            -> open and move straight up

    The retreat drops a lifted object, so the data holds object motion the agent does not
    control (falling, bouncing): there the next object state is uncertain but action-independent,
    which separates CAI from an entropy score.
    The position command is ``clip(gain * (target - gripper), -1, 1)`` (one action unit moves
    the mocap 5 cm). Exploration: Gaussian noise of std ``noise_std`` on every action, and with
    probability ``random_prob`` a uniform random action instead. Actions are in ``[-1, 1]^4``.

    Uses the Fetch observation layout (gripper 0:3, object 3:6, finger positions 9:11; see
    :data:`torchrl_oc.envs.fetch.FETCH_ENTITY_SLICES`).

    Args:
        noise_std: std of the Gaussian action noise.
        random_prob: probability of a uniform random action.
        gain: proportional gain of the position command (per metre).
        hover_height: height above the object to approach from (metres).
        align_tol: xy distance under which the gripper counts as above the object (metres).
        grasp_width: summed finger opening (metres) under which the fingers count as closed
            (the block is 5 cm wide; fully open is 10 cm).
        retreat_step: from this step on (read from ``step_count_key``) the policy opens the
            fingers and moves up; ``None`` never retreats.
        generator: optional :class:`torch.Generator` for the noise (CPU).
        observation_key: observation key.
        goal_key: goal position key.
        action_key: where the action is written.
        step_count_key: the step counter (TorchRL ``StepCounter``), read only with
            ``retreat_step``.

    Returns:
        (from ``forward``) the input tensordict with ``action_key`` ``[*B, 4]`` set.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> policy = FetchPickAndPlacePolicy(generator=torch.Generator().manual_seed(0))
        >>> td = TensorDict(observation=torch.randn(5, 3, 25), desired_goal=torch.randn(5, 3, 3),
        ...                 batch_size=[5, 3])
        >>> policy(td)["action"].shape
        torch.Size([5, 3, 4])
    """

    def __init__(
        self,
        *,
        noise_std: float = 0.2,
        random_prob: float = 0.1,
        gain: float = 15.0,
        hover_height: float = 0.05,
        align_tol: float = 0.015,
        grasp_width: float = 0.07,
        retreat_step: int | None = None,
        generator: torch.Generator | None = None,
        observation_key: NestedKey = "observation",
        goal_key: NestedKey = "desired_goal",
        action_key: NestedKey = "action",
        step_count_key: NestedKey = "step_count",
    ):
        super().__init__()
        if noise_std < 0:
            raise ValueError(f"noise_std must be >= 0, got {noise_std}.")
        if not 0.0 <= random_prob <= 1.0:
            raise ValueError(f"random_prob must be a probability in [0, 1], got {random_prob}.")
        self.noise_std = float(noise_std)
        self.random_prob = float(random_prob)
        self.gain = float(gain)
        self.hover_height = float(hover_height)
        self.align_tol = float(align_tol)
        self.grasp_width = float(grasp_width)
        self.generator = generator
        self.observation_key = observation_key
        self.goal_key = goal_key
        self.action_key = action_key
        self.step_count_key = step_count_key
        self.retreat_step = None if retreat_step is None else int(retreat_step)
        self.in_keys = [observation_key, goal_key] + (
            [step_count_key] if retreat_step is not None else []
        )
        self.out_keys = [action_key]

    def scripted_action(self, observation: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """The noise-free action ``[*B, 4]`` for observations ``[*B, 25]`` and goals ``[*B, 3]``."""
        if observation.shape[-1] < 11:
            raise ValueError(
                "FetchPickAndPlacePolicy needs the 25-d Fetch observation (gripper 0:3, object "
                f"3:6, fingers 9:11), got last dimension {observation.shape[-1]}."
            )
        grip = observation[..., 0:3]
        obj = observation[..., 3:6]
        width = observation[..., 9] + observation[..., 10]
        rel = obj - grip
        xy_dist = rel[..., :2].norm(dim=-1)
        aligned = xy_dist <= self.align_tol
        at_height = rel[..., 2].abs() <= 0.01
        closed = width <= self.grasp_width
        grasped = closed & (rel.norm(dim=-1) <= 0.03)
        hover = obj.clone()
        hover[..., 2] = hover[..., 2] + self.hover_height
        # go above -> descend -> (close) -> carry
        target = torch.where(aligned.unsqueeze(-1), obj, hover)
        target = torch.where((aligned & at_height).unsqueeze(-1), grip, target)
        target = torch.where(grasped.unsqueeze(-1), goal, target)
        close = (aligned & at_height) | grasped
        fingers = torch.where(close, -1.0, 1.0).to(observation.dtype).unsqueeze(-1)
        pos = (self.gain * (target - grip)).clamp(-1.0, 1.0)
        return torch.cat([pos, fingers], dim=-1)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        observation = tensordict.get(self.observation_key)
        goal = tensordict.get(self.goal_key)
        action = self.scripted_action(observation, goal)
        if self.retreat_step is not None:
            step = tensordict.get(self.step_count_key).reshape(action.shape[:-1] + (1,))
            retreat = torch.tensor([0.0, 0.0, 1.0, 1.0], dtype=action.dtype, device=action.device)
            action = torch.where(step >= self.retreat_step, retreat, action)
        # draw on the generator's device, then move next to the action
        kw = {"dtype": action.dtype, "generator": self.generator}
        if self.generator is not None:
            kw["device"] = self.generator.device
        if self.noise_std > 0:
            noise = torch.randn(action.shape, **kw).to(action.device)
            action = action + self.noise_std * noise
        if self.random_prob > 0:
            uniform = torch.rand(action.shape, **kw).to(action.device) * 2 - 1
            pick = torch.rand(action.shape[:-1] + (1,), **kw).to(action.device)
            action = torch.where(pick < self.random_prob, uniform, action)
        tensordict.set(self.action_key, action.clamp(-1.0, 1.0))
        return tensordict
