"""Navigation Control (Pesce & Montana, Section 4.1) as a vectorised VMAS scenario.

The particle environment's ``simple_spread``, the paper's Navigation Control:

* ``N`` agents of radius 0.15 (they collide) and ``N`` non-colliding landmarks, all spawned
  uniformly in ``[-1, 1]^2``.
* Observation ``[vel, pos, landmark_k - pos for each landmark k, agent_j - pos for each other
  agent j]`` in index order: ``4 + 2N + 2(N-1) = 4N + 2`` values (the only task whose
  observation grows with ``N``, as in MPE).
* Team reward ``-sum_k min_i |agent_i - landmark_k| - collision_penalty * (colliding pairs)``;
  a pair collides when the centres are closer than the sum of the radii (MPE's
  ``is_collision``). Unlike VMAS's ``simple_spread`` reward (which counts the distance term
  ``N`` times and each collision twice), each term is counted once.
* Landmark ``k`` is occupied when its closest agent is within 0.1; the step is a success when
  all landmarks are occupied (MPE's ``benchmark_data`` and mpe2's ``terminate_on_success``).
* Horizon 25 steps.

Scenario kwargs: ``collision_penalty`` (default 1.0, MPE's -1 per collision) and
``terminate_on_success`` (default ``False``).
"""

from __future__ import annotations

from typing import Any, ClassVar

import torch
from vmas.simulator.core import World

from torchrl_cdc.envs.base import ARENA_HALF_WIDTH, SwarmScenario

OCCUPIED_DISTANCE = 0.1


def landmark_coverage(
    positions: torch.Tensor, landmarks: torch.Tensor, agent_radius: float
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Each landmark's distance to its closest agent ``[..., K]`` and the task's per-step info,
    from agent positions ``[..., N, 2]`` and landmarks ``[..., K, 2]``: colliding pairs, the mean
    of those distances, the landmarks occupied (an agent within ``OCCUPIED_DISTANCE``) and
    success (all of them)."""
    n = positions.shape[-2]
    closest = (
        torch.linalg.vector_norm(landmarks.unsqueeze(-3) - positions.unsqueeze(-2), dim=-1)
        .min(-2)
        .values
    )
    separation = torch.linalg.vector_norm(positions.unsqueeze(-2) - positions.unsqueeze(-3), dim=-1)
    upper = torch.triu(torch.ones(n, n, dtype=torch.bool, device=positions.device), 1)
    occupied = (closest < OCCUPIED_DISTANCE).sum(-1).float()
    return closest, {
        "collisions": ((separation < 2 * agent_radius) & upper).flatten(-2).sum(-1).float(),
        "distance": closest.mean(-1),
        "occupied_landmarks": occupied,
        "success": (occupied == landmarks.shape[-2]).float(),
    }


class NavigationScenario(SwarmScenario):
    """Navigation Control: cover every landmark while avoiding collisions."""

    name: ClassVar[str] = "navigation"
    horizon: ClassVar[int] = 25
    scenario_defaults: ClassVar[dict[str, Any]] = {
        "collision_penalty": 1.0,
        "terminate_on_success": False,
    }
    agent_radius: ClassVar[float] = 0.15
    landmark_radius: ClassVar[float] = 0.05

    def build_entities(self, world: World) -> None:
        n = self.n_agents
        self.add_agents(world, collide=True)
        self.add_landmarks(world, n)
        self.landmark_pos = torch.zeros(world.batch_dim, n, world.dim_p, device=world.device)
        index = torch.arange(n, device=world.device)
        # others[i] lists the agents other than i, in index order.
        self._others = index.repeat(n, 1)[index.view(-1, 1) != index].view(n, n - 1)

    def reset_entities(self, env_index: int | None) -> None:
        n = self.n_agents
        self.scatter_agents(env_index)
        landmarks = self.uniform(env_index, n, ARENA_HALF_WIDTH)
        self.place(self.world.landmarks, landmarks, env_index)
        self.store(self.landmark_pos, landmarks, env_index)

    def compute_step_state(self) -> dict[str, Any]:
        positions = self.agent_positions()  # [B, N, 2]
        velocities = self.agent_velocities()
        batch, n, _ = positions.shape
        to_landmarks = self.landmark_pos.unsqueeze(1) - positions.unsqueeze(2)  # [B, N, K, 2]
        to_agents = positions.unsqueeze(1) - positions.unsqueeze(2)  # [B, i, j, 2]: j - i
        closest, info = landmark_coverage(positions, self.landmark_pos, self.agent_radius)
        others = to_agents[:, torch.arange(n, device=positions.device).unsqueeze(1), self._others]
        obs = torch.cat(
            (
                velocities,
                positions,
                to_landmarks.flatten(2),
                others.flatten(2),
            ),
            dim=-1,
        )
        reward = -closest.sum(-1) - self.config["collision_penalty"] * info["collisions"]
        return {"obs": obs, "reward": reward, "success": info["success"] > 0, "info": info}
