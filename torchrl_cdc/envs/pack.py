"""Dynamic Pack Control (Pesce & Montana, Section 4.1) as a vectorised VMAS scenario.

The paper describes the task in one paragraph ("N agents, of which two are leaders and N-2 are
members, and one landmark ... Once a landmark is occupied, it moves to a different location. The
landmark location is accessible only to the leaders, while the members are blind") and no public
implementation exists, so every other choice below is ours:

* Agents: ``agent_0`` and ``agent_1`` are the leaders, the others members; ``N >= 3``
  (4 in the paper's basic version, 8 in the scalable one). All have radius 0.05, like
  Formation Control's agents, and spawn uniformly in ``[-1, 1]^2``.
* Collisions: on by default (``collisions=True``), so the pack has to physically fit around the
  landmark.
* The landmark (radius 0.05, not colliding) spawns uniformly in ``[-1, 1]^2``.
* Catch: the landmark is caught at a step when every agent's centre is within ``catch_radius``
  (default 0.25) of it. Eight agents of radius 0.05 fit with their centres inside 0.25 with room
  to spare (seven around one need a ring of radius 0.1 between centres; the
  densest packing of eight needs centres within about 0.12), and at the oracle's speed a pack
  reaches a fresh landmark within the 50-step horizon, with time for more catches.
* Respawn: on a catch the landmark jumps to a new uniform point of ``[-1, 1]^2`` at least
  ``2 * catch_radius`` from where it was, so the pack, all within ``catch_radius`` of the old
  point, cannot catch the new one without moving (rejection sampling with 16 vectorised
  candidates; if all fail, the farthest of them: probability below 1e-10 at the default
  ``catch_radius``, about 0.2 at 0.75, where ``2 * catch_radius`` is most of the arena).
* Team reward each step: ``-mean_i |agent_i - landmark|`` plus ``catch_bonus`` (default 10.0)
  on a catch step. Distances are measured before the respawn, so a catch step is not penalised
  for the jump; the observation of that step already shows the new landmark.
* Observations, 7 values whatever ``N``: leaders ``[vel, pos, landmark - pos, 1]``, members
  ``[vel, pos, 0, 0, 0]`` (the last entry tells leaders from members).
* Horizon 50 steps. ``terminate_on_success`` ends the episode at the first catch.
* Per-step info: ``caught`` (1 on a catch step), ``max_distance`` (farthest agent from the
  landmark) and ``mean_distance``, both measured before any respawn.
"""

from __future__ import annotations

from typing import Any, ClassVar

import torch
from vmas.simulator.core import World
from vmas.simulator.utils import Color

from torchrl_cdc.envs.base import ARENA_HALF_WIDTH, SwarmScenario

N_LEADERS = 2
RESPAWN_CANDIDATES = 16


class PackScenario(SwarmScenario):
    """Dynamic Pack Control: the whole pack must reach a landmark that only leaders see."""

    name: ClassVar[str] = "pack"
    horizon: ClassVar[int] = 50
    min_agents: ClassVar[int] = N_LEADERS + 1
    scenario_defaults: ClassVar[dict[str, Any]] = {
        "catch_radius": 0.25,
        "catch_bonus": 10.0,
        "collisions": True,
        "terminate_on_success": False,
    }
    agent_radius: ClassVar[float] = 0.05
    landmark_radius: ClassVar[float] = 0.05

    @classmethod
    def check_config(cls, n_agents: int, config: dict[str, Any]) -> None:
        if config["catch_radius"] <= 0:
            raise ValueError(f"pack: catch_radius must be > 0, got {config['catch_radius']}")

    def agent_color(self, index: int) -> Color:
        return Color.RED if index < N_LEADERS else Color.BLUE

    def build_entities(self, world: World) -> None:
        self.add_agents(world, self.config["collisions"])
        self.add_landmarks(world, 1)
        batch, device = world.batch_dim, world.device
        self.landmark_pos = torch.zeros(batch, world.dim_p, device=device)
        self.caught = torch.zeros(batch, dtype=torch.bool, device=device)
        self.mean_distance = torch.zeros(batch, device=device)
        self.max_distance = torch.zeros(batch, device=device)
        self._is_leader = (torch.arange(self.n_agents, device=device) < N_LEADERS).view(1, -1, 1)

    def reset_entities(self, env_index: int | None) -> None:
        self.scatter_agents(env_index)
        landmark = self.uniform(env_index, 1, ARENA_HALF_WIDTH)
        self.place(self.world.landmarks, landmark, env_index)
        self.store(self.landmark_pos, landmark[:, 0], env_index)
        # A reset is not a catch; the distances are those of the fresh layout.
        distances = self._distances()
        rows = slice(None) if env_index is None else env_index
        self.caught[rows] = False
        self.mean_distance[rows] = distances.mean(-1)[rows]
        self.max_distance[rows] = distances.max(-1).values[rows]

    def _distances(self) -> torch.Tensor:
        return torch.linalg.vector_norm(
            self.agent_positions() - self.landmark_pos.unsqueeze(1), dim=-1
        )

    def after_physics(self) -> None:
        distances = self._distances()
        self.mean_distance = distances.mean(-1)
        self.max_distance = distances.max(-1).values
        self.caught = self.max_distance < self.config["catch_radius"]
        if self.caught.any():
            self._respawn(self.caught)

    def _respawn(self, where: torch.Tensor) -> None:
        batch = self.world.batch_dim
        candidates = self.uniform(None, RESPAWN_CANDIDATES, ARENA_HALF_WIDTH)  # [B, C, 2]
        distance = torch.linalg.vector_norm(candidates - self.landmark_pos.unsqueeze(1), dim=-1)
        far = distance >= 2 * self.config["catch_radius"]
        # The first far enough candidate, or failing that the farthest one.
        chosen = torch.where(far.any(-1), far.int().argmax(-1), distance.argmax(-1))
        new = candidates[torch.arange(batch, device=self.world.device), chosen]
        self.landmark_pos = torch.where(where.unsqueeze(-1), new, self.landmark_pos)
        self.world.landmarks[0].set_pos(self.landmark_pos, batch_index=None)

    def compute_step_state(self) -> dict[str, Any]:
        positions = self.agent_positions()
        velocities = self.agent_velocities()
        to_landmark = self.landmark_pos.unsqueeze(1) - positions
        leader = self._is_leader.expand(positions.shape[0], -1, -1).float()
        obs = torch.cat((velocities, positions, to_landmark * leader, leader), dim=-1)
        reward = -self.mean_distance + self.config["catch_bonus"] * self.caught.float()
        return {
            "obs": obs,
            "reward": reward,
            "success": self.caught.clone(),
            "info": {
                "caught": self.caught.float(),
                "max_distance": self.max_distance.clone(),
                "mean_distance": self.mean_distance.clone(),
            },
        }
