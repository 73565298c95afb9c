"""Line Control (Pesce & Montana, Section 4.1) as a vectorised VMAS scenario.

The paper takes the task from Agarwal, Kumar & Sycara (2019) (their ``simple_line``); this
follows their code:

* ``N`` agents of radius 0.03 spawn uniformly in ``[-1, 1]^2``; two landmarks of radius 0.02:
  ``L0`` uniform in ``[-0.25, 0.25]^2`` and ``L1 = L0 + 1.25 (cos t, sin t)`` with ``t``
  uniform in ``[0, 2*pi)``, turned by 5 degree steps until ``L1`` lies strictly inside
  ``[-1, 1]^2`` (done for all 72 candidate turns at once; one always fits since
  ``|L0| <= 0.25``).
* Targets, fixed at reset: ``N`` evenly spaced points from ``L0`` to ``L1`` inclusive.
* Optimal agent-target assignment every step, team reward ``-mean_i min(d_i, 2)`` and success
  when every ``d_i < 0.05``, as in :mod:`.formation`.
* Observation ``[vel, pos, L0 - pos, L1 - pos]`` (8 values, whatever ``N``).
* Horizon 50 steps.

Scenario kwargs: ``collisions`` (default ``True``, as Agarwal et al.'s agents collide) and
``terminate_on_success`` (default ``False``).
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import torch
from vmas.simulator.core import World

from torchrl_cdc.envs.base import ARENA_HALF_WIDTH
from torchrl_cdc.envs.formation import (
    TargetMatchingScenario,
    assignment_outcome,
    matched_step_state,
)

LINE_LENGTH = 1.25
START_HALF_WIDTH = 0.25  # the segment's first end spawns in [-0.25, 0.25]^2
TURN_STEP = math.radians(5)
TURN_CANDIDATES = 72  # a full turn in 5 degree steps


def line_targets(start: torch.Tensor, span: torch.Tensor, n_agents: int) -> torch.Tensor:
    """The targets (..., N, 2): ``N`` evenly spaced points from ``start`` to ``start + span``
    inclusive, for ``start`` and ``span`` (..., 2)."""
    fractions = torch.linspace(0, 1, n_agents, device=start.device).view(-1, 1)
    return start.unsqueeze(-2) + fractions * span.unsqueeze(-2)


class LineScenario(TargetMatchingScenario):
    """Line Control: spread evenly along the segment between the two landmarks."""

    name: ClassVar[str] = "line"
    n_landmarks: ClassVar[int] = 2
    agent_radius: ClassVar[float] = 0.03
    landmark_radius: ClassVar[float] = 0.02

    def build_buffers(self, world: World) -> None:
        self.landmark_pos = torch.zeros(world.batch_dim, 2, world.dim_p, device=world.device)
        self.target_pos = torch.zeros(
            world.batch_dim, self.n_agents, world.dim_p, device=world.device
        )

    def reset_entities(self, env_index: int | None) -> None:
        device = self.world.device
        self.scatter_agents(env_index)
        start = self.uniform(env_index, 1, START_HALF_WIDTH)[:, 0]  # [b, 2]
        first_turn = 2 * math.pi * torch.rand(start.shape[0], 1, device=device)
        turns = first_turn + TURN_STEP * torch.arange(TURN_CANDIDATES, device=device)
        ends = start.unsqueeze(1) + LINE_LENGTH * torch.stack((turns.cos(), turns.sin()), dim=-1)
        inside = (ends.abs() < ARENA_HALF_WIDTH).all(-1)  # [b, 72]
        chosen = inside.int().argmax(-1)  # first candidate inside
        angle = turns.gather(1, chosen.unsqueeze(1))  # [b, 1]
        direction = torch.cat((angle.cos(), angle.sin()), dim=-1)  # [b, 2]
        end = start + LINE_LENGTH * direction
        landmarks = torch.stack((start, end), dim=1)
        targets = line_targets(start, LINE_LENGTH * direction, self.n_agents)
        self.place(self.world.landmarks, landmarks, env_index)
        self.store(self.landmark_pos, landmarks, env_index)
        self.store(self.target_pos, targets, env_index)

    def compute_step_state(self) -> dict[str, Any]:
        positions = self.agent_positions()
        velocities = self.agent_velocities()
        outcome = assignment_outcome(positions, self.target_pos)
        start = self.landmark_pos[:, :1] - positions
        end = self.landmark_pos[:, 1:] - positions
        observation = torch.cat((velocities, positions, start, end), dim=-1)
        return matched_step_state(observation, self.target_pos.clone(), outcome)
