"""Formation Control (Pesce & Montana, Section 4.1) as a vectorised VMAS scenario.

The paper takes the task from Agarwal, Kumar & Sycara (2019), "Learning transferable cooperative
behavior in multi-agent teams" (their ``simple_formation``); this follows their code:

* ``N`` agents of radius 0.05 spawn uniformly in ``[-1, 1]^2``; one landmark of radius 0.03
  spawns uniformly in ``[-0.5, 0.5]^2``.
* Targets: the vertices of a regular ``N``-gon of radius 0.5 centred on the landmark, rotated so
  that one vertex lies in the direction of the agent with the smallest angle around the landmark
  (angles in ``[0, 2*pi)`` from the +x axis); recomputed every step.
* Agents are matched to targets by an optimal assignment (:mod:`.assignment`); with ``d_i`` the
  matched distances, the team reward is ``-mean_i min(d_i, 2)`` and the step is a success when
  every ``d_i < 0.05``.
* Observation ``[vel, pos, landmark - pos]`` (6 values, whatever ``N``): agents do not see
  each other.
* Horizon 50 steps.

Scenario kwargs: ``collisions`` (default ``True``: agent-agent collisions, as in Agarwal et al.'s
``simple_formation``, whose agents have ``collide = True``) and ``terminate_on_success``
(default ``False``: fixed-length episodes, the paper's protocol).
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import torch
from vmas.simulator.core import World

from torchrl_cdc.envs.assignment import matched_costs, min_cost_assignment
from torchrl_cdc.envs.base import SwarmScenario

SUCCESS_DISTANCE = 0.05
DISTANCE_CLIP = 2.0
TARGET_RADIUS = 0.5  # of the polygon of targets
LANDMARK_HALF_WIDTH = 0.5  # the landmark spawns in [-0.5, 0.5]^2


def assignment_outcome(positions: torch.Tensor, targets: torch.Tensor) -> dict[str, torch.Tensor]:
    """Optimal matching of agents to targets and the reward/success it implies.

    Shared by Formation and Line Control. ``positions`` and ``targets`` are ``[B, N, 2]``.
    """
    cost = torch.linalg.vector_norm(positions.unsqueeze(2) - targets.unsqueeze(1), dim=-1)
    assignment = min_cost_assignment(cost)
    distances = matched_costs(cost, assignment)
    return {
        "assignment": assignment,
        "matched_distance": distances,
        "reward": -distances.clamp(max=DISTANCE_CLIP).mean(-1),
        "success": (distances < SUCCESS_DISTANCE).all(-1),
    }


def matched_step_state(
    observation: torch.Tensor, targets: torch.Tensor, outcome: dict[str, torch.Tensor]
) -> dict[str, Any]:
    """A step of Formation or Line: observation, reward, success and the per-agent info
    (matched distance and the index of the matched target) from :func:`assignment_outcome`."""
    return {
        "obs": observation,
        "reward": outcome["reward"],
        "success": outcome["success"],
        "targets": targets,
        "assignment": outcome["assignment"],
        "info": {
            "success": outcome["success"].float(),
            "distance": outcome["matched_distance"].mean(-1),
            "matched_distance": outcome["matched_distance"],
            "matched_target": outcome["assignment"].float(),
        },
    }


class TargetMatchingScenario(SwarmScenario):
    """Formation and Line Control: agents matched to targets set by landmarks.

    Both score a step with :func:`assignment_outcome`, last 50 steps and take the kwargs
    ``collisions`` and ``terminate_on_success``. Subclasses with more than one landmark set
    :attr:`n_landmarks`, and allocate their per-environment buffers in :meth:`build_buffers`.
    """

    horizon: ClassVar[int] = 50
    scenario_defaults: ClassVar[dict[str, Any]] = {
        "collisions": True,
        "terminate_on_success": False,
    }
    n_landmarks: ClassVar[int] = 1

    def build_entities(self, world: World) -> None:
        self.add_agents(world, self.config["collisions"])
        self.add_landmarks(world, self.n_landmarks)
        self.build_buffers(world)

    def build_buffers(self, world: World) -> None:
        raise NotImplementedError


class FormationScenario(TargetMatchingScenario):
    """Formation Control: form a regular ``N``-gon of radius 0.5 around the landmark."""

    name: ClassVar[str] = "formation"
    agent_radius: ClassVar[float] = 0.05
    landmark_radius: ClassVar[float] = 0.03

    def build_buffers(self, world: World) -> None:
        self.landmark_pos = torch.zeros(world.batch_dim, world.dim_p, device=world.device)
        self._vertex_angles = torch.arange(
            self.n_agents, device=world.device, dtype=torch.float32
        ) * (2 * math.pi / self.n_agents)

    def reset_entities(self, env_index: int | None) -> None:
        self.scatter_agents(env_index)
        landmark = self.uniform(env_index, 1, LANDMARK_HALF_WIDTH)
        self.place(self.world.landmarks, landmark, env_index)
        self.store(self.landmark_pos, landmark[:, 0], env_index)

    def targets(self, positions: torch.Tensor) -> torch.Tensor:
        """``[B, N, 2]`` polygon vertices anchored on the smallest-angle agent."""
        centre = self.landmark_pos.unsqueeze(1)
        relative = positions - centre
        angles = torch.atan2(relative[..., 1], relative[..., 0]) % (2 * math.pi)
        vertex = angles.min(-1, keepdim=True).values + self._vertex_angles
        return centre + TARGET_RADIUS * torch.stack((vertex.cos(), vertex.sin()), dim=-1)

    def compute_step_state(self) -> dict[str, Any]:
        positions = self.agent_positions()
        velocities = self.agent_velocities()
        targets = self.targets(positions)
        outcome = assignment_outcome(positions, targets)
        landmark = self.landmark_pos.unsqueeze(1).expand_as(positions)
        observation = torch.cat((velocities, positions, landmark - positions), dim=-1)
        return matched_step_state(observation, targets, outcome)
