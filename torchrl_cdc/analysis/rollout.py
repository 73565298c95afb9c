"""Greedy rollouts of a trained run that record the communication graph (paper Section 4.4).

The communication analysis of the paper (Figs. 5-6, Table 3) needs, at every step ``t`` of an
episode, the agents' and landmarks' positions and the weight matrix ``H^t`` of the messages
(Eq. 6, the stable heat kernel for CDC). :func:`record_rollout` runs a policy for one episode
in each of the env's vectorised environments and captures ``H^t`` with a forward hook on every
:class:`~torchrl_cdc.modules.MessageWeighting` inside the policy, so it works for any policy
built from :class:`~torchrl_cdc.modules.HeatKernelAttention` (CDC, its ablations, the IPPO
heat-kernel agent) without rebuilding it.

``H^t`` is computed from the observation of step ``t``, i.e. from the positions *before* the
step's action; ``positions[:, t]`` holds those positions, and ``positions[:, T]`` the final ones.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from torch import Tensor
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_cdc.envs import episode_horizon, scenario_name, scenario_of
from torchrl_cdc.envs.base import check_positive_int
from torchrl_cdc.envs.metrics import episode_metrics
from torchrl_cdc.envs.pack import N_LEADERS
from torchrl_cdc.keys import AGENTS
from torchrl_cdc.modules import MessageWeighting
from torchrl_cdc.training.evaluation import EVALUATION_SEED
from torchrl_cdc.training.run_loader import LoadedRun, load_run, make_run_env

__all__ = [
    "CommunicationRollout",
    "LoadedRun",
    "capture_message_weights",
    "communicates",
    "load_run",
    "record_rollout",
    "rollout_run",
]

# Pairwise messages are (N, N, F) per step; a rollout keeps only what the analysis reads.
_BULKY_KEYS = (AGENTS.pairwise_message, AGENTS.message)


@dataclass
class CommunicationRollout:
    """One greedy episode per environment, with the communication graph at every step.

    Shapes use ``E`` episodes, ``T`` steps, ``N`` agents and ``L`` landmarks.

    Attributes:
        scenario: task name (``"formation"``, ``"pack"``, ...).
        heat_kernel: ``H^t`` (E, T, N, N), the message weights of Eq. 6 at each step; None for
            a rollout recorded without the graph (a policy that does not communicate).
        positions: agent positions (E, T + 1, N, 2); index ``t < T`` is where ``H^t`` was built.
        landmarks: landmark positions (E, T + 1, L, 2), same indexing.
        lengths: (E,) number of steps of each episode (``T`` unless it terminated early).
        leaders: indices of the leader agents (Pack: agents 0 and 1), drawn in red.
        metrics: the paper's per-episode metrics for the task, ``{name: (E,)}``, as computed by
            :func:`torchrl_cdc.envs.evaluate`.
        rollout: the stacked ``[E, T]`` TensorDict of the steps (without pairwise messages).
    """

    scenario: str
    heat_kernel: Tensor | None
    positions: Tensor
    landmarks: Tensor
    lengths: Tensor
    leaders: tuple[int, ...]
    metrics: dict[str, Tensor]
    rollout: TensorDictBase = field(repr=False)

    @property
    def n_episodes(self) -> int:
        return self.positions.shape[0]

    @property
    def n_agents(self) -> int:
        return self.positions.shape[2]

    def episode_heat_kernel(self, episode: int) -> Tensor:
        """``H^t`` (T_e, N, N) over the steps of one episode."""
        if self.heat_kernel is None:
            raise ValueError("this rollout was recorded without the communication graph")
        return self.heat_kernel[episode, : int(self.lengths[episode])]

    def mean_heat_kernel(self, episode: int) -> Tensor:
        """The episode average ``(sum_t H^t) / T`` of paper Fig. 6 (N, N)."""
        return self.episode_heat_kernel(episode).mean(0)

    def steps_within(self) -> Tensor:
        """(E, T) bool: the steps before each episode's end (those that count)."""
        steps = self.positions.shape[1] - 1
        return torch.arange(steps, device=self.lengths.device) < self.lengths.unsqueeze(1)

    def step_motion(self) -> Tensor:
        """(E, T, N): the distance each agent moves in each step."""
        return torch.linalg.vector_norm(self.positions.diff(dim=1), dim=-1)

    def at_last_step(self, values: Tensor) -> Tensor:
        """``values`` (E, T, ...) at each episode's last step: (E, ...)."""
        return values[torch.arange(self.n_episodes), (self.lengths - 1).long()]

    def final_positions(self) -> tuple[Tensor, Tensor]:
        """Agent (E, N, 2) and landmark (E, L, 2) positions after each episode's last step."""
        index = self.lengths.long().view(-1, 1, 1, 1)
        agents = self.positions.gather(1, index.expand(-1, 1, *self.positions.shape[2:]))
        landmarks = self.landmarks.gather(1, index.expand(-1, 1, *self.landmarks.shape[2:]))
        return agents[:, 0], landmarks[:, 0]

    def farthest_landmark_distance(self) -> Tensor:
        """(E,) distance of the farthest agent to its nearest landmark after the last step."""
        agents, landmarks = self.final_positions()
        distances = torch.cdist(agents, landmarks).min(-1).values
        return distances.max(-1).values


def communicates(policy: torch.nn.Module) -> bool:
    """Whether ``policy`` weights messages with a :class:`MessageWeighting` layer (CDC and its
    ablations do; MADDPG and plain IPPO do not)."""
    return any(isinstance(module, MessageWeighting) for module in policy.modules())


@contextmanager
def capture_message_weights(policy: torch.nn.Module) -> Iterator[list[Tensor]]:
    """Record the weight matrix ``W`` of every :class:`MessageWeighting` call inside ``policy``.

    Yields a list that receives one (..., N, N) tensor (detached) per call, in call order.

    Raises:
        ValueError: ``policy`` has no message-weighting layer (e.g. MADDPG or plain IPPO).
    """
    layers = [module for module in policy.modules() if isinstance(module, MessageWeighting)]
    if not layers:
        raise ValueError(
            f"{type(policy).__name__} has no MessageWeighting (HeatKernelAttention) layer; "
            "only communicating policies have a graph to analyse"
        )
    captured: list[Tensor] = []

    def hook(module: torch.nn.Module, args: Any, output: tuple[Tensor, Tensor]) -> None:
        captured.append(output[1].detach())

    handles = [layer.register_forward_hook(hook) for layer in layers]
    try:
        yield captured
    finally:
        for handle in handles:
            handle.remove()


def leaders_of(scenario: str) -> tuple[int, ...]:
    """Agents drawn as leaders: Pack's ``agent_0`` and ``agent_1``; none elsewhere."""
    return tuple(range(N_LEADERS)) if scenario == "pack" else ()


def record_rollout(
    policy: Callable[[TensorDictBase], TensorDictBase],
    env: EnvBase,
    *,
    max_steps: int | None = None,
    graph: bool | None = True,
    messages: bool = False,
) -> CommunicationRollout:
    """Run one greedy episode in each of ``env``'s environments and record the graph.

    Args:
        policy: the policy, run under ``torch.no_grad()`` and
            ``ExplorationType.DETERMINISTIC``, as in evaluation.
        env: a VMAS env built by :func:`torchrl_cdc.envs.make_env`; it is reset first.
        max_steps: stop after this many steps (default: the task's horizon). The metrics of a
            truncated episode are those of its steps so far.
        graph: record ``H^t``; the policy must then contain a :class:`MessageWeighting` layer.
            False records positions and metrics only (``heat_kernel`` is None); None records
            the graph where the policy has one (e.g. to draw any run's episode).
        messages: also keep each agent's weighted message ``m_u`` (E, T, N, F) in
            ``rollout`` (the pairwise ``c_uv`` are never kept).
    """
    scenario = scenario_of(env)
    dropped = (AGENTS.pairwise_message,) if messages else _BULKY_KEYS
    task = scenario_name(env)
    steps = episode_horizon(env) if max_steps is None else min(max_steps, episode_horizon(env))
    if steps < 1:
        raise ValueError(f"max_steps must be positive, got {max_steps}")
    if graph is None:
        graph = communicates(policy)

    def snapshot() -> tuple[Tensor, Tensor]:
        agents = torch.stack([agent.state.pos for agent in scenario.world.agents], 1)
        landmarks = torch.stack([mark.state.pos for mark in scenario.world.landmarks], 1)
        return agents.detach().clone(), landmarks.detach().clone()

    positions, landmarks, records = [], [], []
    with (
        torch.no_grad(),
        set_exploration_type(ExplorationType.DETERMINISTIC),
        capture_message_weights(policy) if graph else nullcontext() as weights,
    ):
        td = env.reset()
        for _ in range(steps):
            agents, marks = snapshot()
            positions.append(agents)
            landmarks.append(marks)
            td = policy(td)
            if graph:
                td.set(AGENTS.heat_kernel, weights[-1])
            td = env.step(td)
            records.append(td.exclude(*dropped).clone())
            td = env.step_mdp(td)
        agents, marks = snapshot()
        positions.append(agents)
        landmarks.append(marks)
    rollout = torch.stack(records, dim=1)
    done = rollout.get(("next", "done")).reshape(rollout.shape).bool()
    lengths = torch.where(
        done.any(1), done.long().argmax(1) + 1, torch.full_like(done[:, 0], steps, dtype=torch.long)
    )
    return CommunicationRollout(
        scenario=task,
        heat_kernel=rollout.get(AGENTS.heat_kernel).float() if graph else None,
        positions=torch.stack(positions, 1),
        landmarks=torch.stack(landmarks, 1),
        lengths=lengths,
        leaders=leaders_of(task),
        metrics=episode_metrics(task, rollout, env),
        rollout=rollout,
    )


def rollout_run(
    run_dir: str | Path,
    *,
    episodes: int = 10,
    n_agents: int | None = None,
    checkpoint: str = "best.pt",
    seed: int = EVALUATION_SEED,
    max_steps: int | None = None,
    device: str | None = None,
    graph: bool | None = True,
    messages: bool = False,
) -> tuple[CommunicationRollout, LoadedRun]:
    """Roll out ``episodes`` greedy episodes of a saved run (optionally with another team size).

    The envs are built from the run's own task settings; ``seed`` defaults to the one of
    :func:`torchrl_cdc.training.evaluation.evaluate_run`, so the metrics match it. ``graph``
    and ``messages`` are those of :func:`record_rollout`.
    """
    check_positive_int("episodes", episodes)
    env = make_run_env(run_dir, episodes, seed=seed, n_agents=n_agents, device=device)
    loaded = load_run(run_dir, env, checkpoint=checkpoint, device=device)
    rollout = record_rollout(
        loaded.policy, env, max_steps=max_steps, graph=graph, messages=messages
    )
    return rollout, loaded
