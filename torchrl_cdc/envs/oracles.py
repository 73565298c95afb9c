"""Scripted oracle policies with privileged information (solvability checks of the CDC tasks).

The issue asks for evidence that each task is solvable within its horizon with the defaults, and
that the metric code sees it. The oracles read the simulator state (not just each agent's
observation), pick a target per agent and steer to it with a saturated one-step controller
inverting the particle dynamics ``v' = (1 - drag) v + (5 u / m) dt``:

* navigation: an optimal one-to-one assignment of agents to landmarks (:mod:`.assignment`),
  except that two landmarks closer than 0.18 that are each other's nearest are covered by one
  agent at their midpoint (two agents of radius 0.15 cannot both sit within 0.1 of them),
  the agent freed that way staying where it is;
* formation and line: the scenario's own targets and assignment of the current step;
* pack: every agent heads for the landmark (members are blind in their observations, not here).

Continuous actions get the force direction (scaled into ``[-1, 1]^2``); discrete actions the closest
of MPE's 5 choices (one-hot or categorical, following the action spec); mpe2's 5-D continuous
actions the positive and negative parts. The PettingZoo ``simple_spread_v3`` env is handled from its
observations, which contain all landmark and agent positions.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict import TensorDictBase
from torchrl.data import Categorical, OneHot
from torchrl.envs import EnvBase

from torchrl_cdc.envs.assignment import min_cost_assignment
from torchrl_cdc.envs.base import (
    AGENT_MASS,
    FORCE_MULTIPLIER,
    MPE_DISCRETE_FORCES,
    PARTICLE_DRAG,
    PARTICLE_DT,
)
from torchrl_cdc.envs.make_env import scenario_name, scenario_of
from torchrl_cdc.envs.pettingzoo import pettingzoo_info
from torchrl_cdc.keys import AGENTS

# Fraction of the remaining distance the controller tries to close in one step.
APPROACH_GAIN = 0.5
SHARED_LANDMARK_DISTANCE = 0.18


def oracle_policy(env: EnvBase) -> Callable[[TensorDictBase], TensorDictBase]:
    """A scripted policy for the task of ``env`` (built by :func:`~torchrl_cdc.envs.make_env`).

    The returned callable reads the live simulator behind ``env``, so it must act on the
    tensordict of that env's current step (as in ``env.rollout(..., policy=...)``); it writes
    ``("agents", "action")`` and returns the tensordict.
    """
    return ScriptedOracle(env)


class ScriptedOracle:
    """See :func:`oracle_policy`."""

    def __init__(self, env: EnvBase) -> None:
        self.env = env
        self.task = scenario_name(env)
        self.pettingzoo = pettingzoo_info(env)
        self.action_spec = env.full_action_spec[AGENTS.action]

    def __call__(self, tensordict: TensorDictBase) -> TensorDictBase:
        positions, velocities, targets = self._plan(tensordict)
        force = steer(positions, velocities, targets)
        action = self._encode(force).reshape(self.action_spec.shape)
        tensordict.set(AGENTS.action, action)
        return tensordict

    def _plan(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        if self.pettingzoo is not None:
            observation = tensordict.get(AGENTS.observation)
            n = self.pettingzoo.n_agents
            velocities, positions = observation[..., 0:2], observation[..., 2:4]
            landmarks = positions[..., :1, :] + observation[..., 0, 4 : 4 + 2 * n].unflatten(
                -1, (n, 2)
            )
            return positions, velocities, _navigation_targets(positions, landmarks)
        scenario = scenario_of(self.env)
        positions, velocities = scenario.agent_positions(), scenario.agent_velocities()
        if self.task == "navigation":
            targets = _navigation_targets(positions, scenario.landmark_pos)
        elif self.task in ("formation", "line"):
            state = scenario.step_state()
            index = state["assignment"].unsqueeze(-1).expand(-1, -1, 2)
            targets = state["targets"].gather(1, index)
        elif self.task == "pack":
            targets = scenario.landmark_pos.unsqueeze(1).expand_as(positions)
        else:
            raise ValueError(f"no oracle for task {self.task!r}")
        return positions, velocities, targets

    def _encode(self, force: torch.Tensor) -> torch.Tensor:
        spec = self.action_spec
        if isinstance(spec, (OneHot, Categorical)):
            choices = torch.tensor(MPE_DISCRETE_FORCES, device=force.device)
            closest = torch.linalg.vector_norm(force.unsqueeze(-2) - choices, dim=-1).argmin(-1)
            if isinstance(spec, OneHot):
                return torch.nn.functional.one_hot(closest, len(choices)).to(spec.dtype)
            return closest.to(spec.dtype)
        if spec.shape[-1] == 2:
            return force.to(spec.dtype)
        if spec.shape[-1] == 5:  # mpe2: (no-op, -x, +x, -y, +y) intensities in [0, 1]
            negative, positive = (-force).clamp(min=0), force.clamp(min=0)
            parts = (negative[..., 0], positive[..., 0], negative[..., 1], positive[..., 1])
            return torch.stack((torch.zeros_like(force[..., 0]), *parts), dim=-1).to(spec.dtype)
        raise ValueError(f"unsupported action spec {spec}")


def steer(positions: torch.Tensor, velocities: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """Control in ``[-1, 1]^2`` that closes :data:`APPROACH_GAIN` of the gap in one step."""
    wanted_velocity = APPROACH_GAIN * (targets - positions) / PARTICLE_DT
    control = (wanted_velocity - (1 - PARTICLE_DRAG) * velocities) * AGENT_MASS
    control = control / (FORCE_MULTIPLIER * PARTICLE_DT)
    # Scale rather than clip, to keep the direction when saturated.
    return control / control.abs().amax(-1, keepdim=True).clamp(min=1.0)


def _navigation_targets(positions: torch.Tensor, landmarks: torch.Tensor) -> torch.Tensor:
    """``[B, N, 2]`` targets covering the ``[B, N, 2]`` landmarks (see the module docstring)."""
    n = landmarks.shape[-2]
    index = torch.arange(n, device=landmarks.device)
    separation = torch.linalg.vector_norm(landmarks.unsqueeze(-2) - landmarks.unsqueeze(-3), dim=-1)
    separation = separation.masked_fill(index == index.unsqueeze(-1), float("inf"))
    nearest_distance, nearest = separation.min(-1)
    mutual = (nearest.gather(-1, nearest) == index) & (nearest_distance < SHARED_LANDMARK_DISTANCE)
    partner = landmarks.gather(-2, nearest.unsqueeze(-1).expand_as(landmarks))
    sites = torch.where(
        (mutual & (index < nearest)).unsqueeze(-1), (landmarks + partner) / 2, landmarks
    )
    redundant = mutual & (index > nearest)  # covered by its partner's site
    cost = torch.linalg.vector_norm(positions.unsqueeze(-2) - sites.unsqueeze(-3), dim=-1)
    cost = cost.masked_fill(redundant.unsqueeze(-2), 0.0)
    assignment = min_cost_assignment(cost)
    targets = sites.gather(-2, assignment.unsqueeze(-1).expand(*assignment.shape, 2))
    idle = redundant.gather(-1, assignment)
    return torch.where(idle.unsqueeze(-1), positions, targets)
