"""Shared VMAS machinery for the CDC swarm tasks (Pesce & Montana, Section 4.1).

The paper ran its four tasks on the Multi-Agent Particle Environment (MPE, Lowe et al. 2017).
:class:`SwarmScenario` reproduces the MPE physics on VMAS so the tasks vectorise over thousands of
environments:

* ``World(dt=0.1, drag=0.25)``, agents of mass 1 whose actions are multiplied by 5 (MPE's
  ``accel``/``sensitivity``); VMAS's default collision force (100) and contact margin (1e-3)
  equal MPE's ``contact_force`` and ``contact_margin``, and VMAS integrates like the original
  MPE (velocity first, then position), so trajectories match it to float32 rounding (tested).
  mpe2, PettingZoo's current MPE, moves the position with the old velocity first; its
  trajectories differ slightly from both.
* Continuous actions: a 2-D force in ``[-1, 1]^2`` (times 5). Discrete actions: the particle
  environment's 5 choices, in MPE's order ``0`` no-op, ``1`` -x, ``2`` +x, ``3`` -y, ``4`` +y
  (VMAS's own discrete mode has 9 choices, so :class:`FiveWayDiscreteDynamics` supplies MPE's).
* Agents are named ``agent_0`` ... ``agent_{N-1}`` so TorchRL groups them as ``"agents"``, and
  every agent receives the same team reward.

Each subclass computes everything a step needs (observations of all agents, team reward, success,
per-step info) once per step in :meth:`SwarmScenario.compute_step_state`, vectorised over
environments and agents; VMAS's per-agent ``observation``/``reward``/``info`` calls slice it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, ClassVar

import torch
from vmas.simulator.core import Agent, Entity, Landmark, Sphere, World
from vmas.simulator.dynamics.common import Dynamics
from vmas.simulator.scenario import BaseScenario
from vmas.simulator.utils import Color

PARTICLE_DT = 0.1
PARTICLE_DRAG = 0.25
AGENT_MASS = 1.0
FORCE_MULTIPLIER = 5.0
ARENA_HALF_WIDTH = 1.0

# Unit force of each MPE discrete action: no-op, -x, +x, -y, +y.
MPE_DISCRETE_FORCES = ((0.0, 0.0), (-1.0, 0.0), (1.0, 0.0), (0.0, -1.0), (0.0, 1.0))


def check_positive_int(name: str, value: Any) -> None:
    """Raise ValueError unless ``value`` is an int (not a bool) of at least 1."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be a positive int, got {value!r}")


class FiveWayDiscreteDynamics(Dynamics):
    """Holonomic dynamics driven by MPE's 5 discrete actions.

    VMAS turns a discrete action ``a`` of an agent with ``discrete_action_nvec=[5]`` into the
    1-D control ``u = level(a) * u_range * u_multiplier`` with levels
    ``(0, -1, -0.5, 0.5, 1)`` for ``a = 0..4``. This recovers ``a`` from ``u`` (the levels are
    exact in float32) and applies MPE's force for it.
    """

    _force_by_level: ClassVar[tuple[tuple[float, float], ...]] = (
        MPE_DISCRETE_FORCES[1],  # level -1   <- action 1
        MPE_DISCRETE_FORCES[2],  # level -0.5 <- action 2
        MPE_DISCRETE_FORCES[0],  # level 0    <- action 0
        MPE_DISCRETE_FORCES[3],  # level 0.5  <- action 3
        MPE_DISCRETE_FORCES[4],  # level 1    <- action 4
    )

    @property
    def needed_action_size(self) -> int:
        return 1

    def process_action(self) -> None:
        action = self.agent.action
        scale = action.u_range_tensor[0] * action.u_multiplier_tensor[0]
        level = torch.round(2 * action.u[:, 0] / scale).long().clamp(-2, 2) + 2
        self.agent.state.force = self._table(action.u.device)[level] * scale

    def _table(self, device: torch.device) -> torch.Tensor:
        table = getattr(self, "_table_cache", None)
        if table is None or table.device != device:
            table = torch.tensor(self._force_by_level, device=device, dtype=torch.float32)
            self._table_cache = table
        return table


class SwarmScenario(BaseScenario):
    """Base class of the CDC tasks: MPE physics, team reward, one computation per step.

    Subclasses set the class attributes and implement :meth:`build_entities`,
    :meth:`reset_entities` and :meth:`compute_step_state`; they may override
    :meth:`after_physics` for events that change the world (Pack's landmark respawn).

    Scenario kwargs (through ``vmas.make_env`` or :func:`torchrl_cdc.envs.make_env`):
    ``n_agents``, the keys of :attr:`scenario_defaults`, and ``mpe_discrete_actions``, which
    :func:`~torchrl_cdc.envs.make_env` sets to ``not continuous_actions`` (with raw VMAS, set it
    together with ``continuous_actions=False`` to get MPE's 5 discrete actions instead of VMAS's 9).
    """

    name: ClassVar[str]
    horizon: ClassVar[int]
    min_agents: ClassVar[int] = 2
    default_n_agents: ClassVar[int] = 4
    scenario_defaults: ClassVar[Mapping[str, Any]] = {}
    agent_radius: ClassVar[float]
    landmark_radius: ClassVar[float]

    # ----------------------------------------------------------------- configuration
    @classmethod
    def validate_config(cls, n_agents: Any, kwargs: Mapping[str, Any]) -> dict[str, Any]:
        """Check the team size and scenario kwargs; return the kwargs merged with the defaults."""
        if isinstance(n_agents, bool) or not isinstance(n_agents, int):
            raise ValueError(f"{cls.name}: n_agents must be an int, got {n_agents!r}")
        if n_agents < cls.min_agents:
            raise ValueError(
                f"{cls.name} needs at least {cls.min_agents} agents, got n_agents={n_agents}"
            )
        unknown = sorted(set(kwargs) - set(cls.scenario_defaults))
        if unknown:
            raise ValueError(
                f"unknown {cls.name} scenario kwargs {unknown}; "
                f"valid ones: {sorted(cls.scenario_defaults)}"
            )
        config = dict(cls.scenario_defaults)
        for key, value in kwargs.items():
            default = cls.scenario_defaults[key]
            if isinstance(default, bool):
                if not isinstance(value, bool):
                    raise ValueError(f"{cls.name}: {key} must be a bool, got {value!r}")
            elif isinstance(default, float):
                if isinstance(value, bool) or not isinstance(value, (int, float)):
                    raise ValueError(f"{cls.name}: {key} must be a number, got {value!r}")
                if not math.isfinite(value) or value < 0:
                    raise ValueError(f"{cls.name}: {key} must be finite and >= 0, got {value}")
                value = float(value)
            config[key] = value
        cls.check_config(n_agents, config)
        return config

    @classmethod
    def check_config(cls, n_agents: int, config: dict[str, Any]) -> None:
        """Task-specific constraints between kwargs; raise ValueError when violated."""

    # ----------------------------------------------------------------- VMAS interface
    def make_world(self, batch_dim: int, device: torch.device, **kwargs: Any) -> World:
        n_agents = kwargs.pop("n_agents", self.default_n_agents)
        self.mpe_discrete_actions = bool(kwargs.pop("mpe_discrete_actions", False))
        self.config = self.validate_config(n_agents, kwargs)
        self.n_agents = n_agents
        world = World(batch_dim, device, dt=PARTICLE_DT, drag=PARTICLE_DRAG)
        self._world = world
        self.build_entities(world)
        self._agent_index = {agent.name: i for i, agent in enumerate(world.agents)}
        self._state: dict[str, Any] | None = None
        return world

    def reset_world_at(self, env_index: int | None = None) -> None:
        self.reset_entities(env_index)
        self._state = None

    def post_step(self) -> None:
        self.after_physics()
        self._state = None

    def observation(self, agent: Agent) -> torch.Tensor:
        return self.step_state()["obs"][:, self._agent_index[agent.name]]

    def reward(self, agent: Agent) -> torch.Tensor:
        return self.step_state()["reward"]

    def info(self, agent: Agent) -> dict[str, torch.Tensor]:
        index = self._agent_index[agent.name]
        return {
            key: value if value.dim() == 1 else value[:, index]
            for key, value in self.step_state()["info"].items()
        }

    def done(self) -> torch.Tensor:
        success = self.step_state()["success"]
        if self.config.get("terminate_on_success", False):
            return success.clone()
        return torch.zeros_like(success)

    # ----------------------------------------------------------------- subclass hooks
    def build_entities(self, world: World) -> None:
        raise NotImplementedError

    def reset_entities(self, env_index: int | None) -> None:
        raise NotImplementedError

    def compute_step_state(self) -> dict[str, Any]:
        """Everything this step exposes, for all environments at once.

        Must return ``obs`` ``[B, N, obs_dim]``, ``reward`` ``[B]`` (the team reward),
        ``success`` ``[B]`` bool and ``info``: a dict of ``[B]`` (team) or ``[B, N]``
        (per-agent) tensors; other entries are free for oracles and tests.
        """
        raise NotImplementedError

    def after_physics(self) -> None:
        """Called after each physics step, before the step's state is computed."""

    # ----------------------------------------------------------------- helpers
    def step_state(self) -> dict[str, Any]:
        """The current step's state (computed on first use after a step or reset)."""
        if self._state is None:
            self._state = self.compute_step_state()
        return self._state

    def make_agent(
        self, index: int, radius: float, collide: bool, color: Color = Color.BLUE
    ) -> Agent:
        discrete = {}
        if self.mpe_discrete_actions:
            discrete = {
                "dynamics": FiveWayDiscreteDynamics(),
                "action_size": 1,
                "discrete_action_nvec": [5],
            }
        return _sphere(
            Agent,
            f"agent_{index}",
            radius,
            collide,
            color,
            mass=AGENT_MASS,
            u_range=1.0,
            u_multiplier=FORCE_MULTIPLIER,
            **discrete,
        )

    @staticmethod
    def make_landmark(index: int, radius: float) -> Landmark:
        return _sphere(Landmark, f"landmark_{index}", radius, False, Color.BLACK, movable=False)

    def add_agents(self, world: World, collide: bool) -> None:
        """``n_agents`` agents of radius :attr:`agent_radius`, coloured by :meth:`agent_color`."""
        for i in range(self.n_agents):
            world.add_agent(self.make_agent(i, self.agent_radius, collide, self.agent_color(i)))

    def add_landmarks(self, world: World, count: int) -> None:
        for i in range(count):
            world.add_landmark(self.make_landmark(i, self.landmark_radius))

    def agent_color(self, index: int) -> Color:
        return Color.BLUE

    def scatter_agents(self, env_index: int | None) -> None:
        """Place every agent uniformly at random in the arena."""
        positions = self.uniform(env_index, self.n_agents, ARENA_HALF_WIDTH)
        self.place(self.world.agents, positions, env_index)

    def batch_size_for(self, env_index: int | None) -> int:
        return self.world.batch_dim if env_index is None else 1

    def uniform(self, env_index: int | None, count: int, half_width: float) -> torch.Tensor:
        """``[B or 1, count, 2]`` points uniform in ``[-half_width, half_width]^2``."""
        shape = (self.batch_size_for(env_index), count, self.world.dim_p)
        points = torch.rand(shape, device=self.world.device, dtype=torch.float32)
        return (2 * points - 1) * half_width

    @staticmethod
    def place(entities: list, positions: torch.Tensor, env_index: int | None) -> None:
        """Set ``entities[i]``'s position to ``positions[:, i]`` (``[B or 1, len, 2]``).

        Velocities need no reset: VMAS zeroes every entity's state before ``reset_world_at``.
        """
        for i, entity in enumerate(entities):
            entity.set_pos(positions[:, i] if env_index is None else positions[0, i], env_index)

    @staticmethod
    def store(buffer: torch.Tensor, value: torch.Tensor, env_index: int | None) -> None:
        """Write ``value`` (``[B or 1, ...]``) into the per-environment ``buffer`` in place."""
        if env_index is None:
            buffer.copy_(value)
        else:
            buffer[env_index] = value[0]

    def agent_positions(self) -> torch.Tensor:
        return torch.stack([agent.state.pos for agent in self.world.agents], dim=1)

    def agent_velocities(self) -> torch.Tensor:
        return torch.stack([agent.state.vel for agent in self.world.agents], dim=1)


def _sphere(
    kind: type[Entity], name: str, radius: float, collide: bool, color: Color, **kwargs: Any
) -> Entity:
    """A non-rotating sphere entity (an agent or a landmark) of the particle world."""
    return kind(
        name=name,
        shape=Sphere(radius=radius),
        collide=collide,
        rotatable=False,
        color=color,
        **kwargs,
    )
