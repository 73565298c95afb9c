"""The recipe interface: what the trainer needs from an algorithm.

A recipe builds, for one environment, the greedy policy used at evaluation, the exploratory
policy the collector runs, the loss and its optimisers, and the update schedule. The trainer
(``torchrl_cdc.training``) drives any recipe the same way: ``learn(batch)`` after every
collected batch, ``state_dict()``/``load_state_dict()`` for checkpoints.

``OffPolicyRecipe`` holds the replay buffer and the paper's schedule: one gradient update with a
batch of ``batch_size`` for every ``frames_per_update`` new transitions.
"""

from __future__ import annotations

import abc
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer, TensorSpec
from torchrl.data.replay_buffers import RandomSampler
from torchrl.envs import EnvBase

from torchrl_cdc.keys import AGENTS, GROUP
from torchrl_cdc.objectives.flags import broadcast_root_flags

# What an off-policy update reads; the actor's intermediate outputs (pairwise messages are
# N x N x F per step) would dominate the buffer's memory.
TRANSITION_KEYS = (
    AGENTS.observation,
    AGENTS.action,
    ("next", *AGENTS.observation),
    ("next", *AGENTS.reward),
    ("next", "done"),
    ("next", "terminated"),
)


@dataclass(frozen=True)
class GroupSizes:
    """What a recipe sizes its networks from: the ``"agents"`` group's specs."""

    observation_dim: int
    n_agents: int
    action_dim: int
    action_spec: TensorSpec

    @classmethod
    def of(cls, env: EnvBase) -> GroupSizes:
        keys = (AGENTS.observation, AGENTS.action)
        specs = (env.observation_spec, env.full_action_spec)
        missing = [key for key, spec in zip(keys, specs) if key not in spec.keys(True, True)]
        if missing:
            raise ValueError(
                f"the recipes act on the {GROUP!r} group of a multi-agent env (VMAS, or "
                f"PettingZoo through torchrl_cdc.envs), and this env has no {missing}"
            )
        action_spec = env.full_action_spec[AGENTS.action]
        return cls(
            observation_dim=env.observation_spec[AGENTS.observation].shape[-1],
            n_agents=action_spec.shape[-2],
            action_dim=action_spec.shape[-1],
            action_spec=action_spec,
        )


class NonFiniteLossError(FloatingPointError):
    """A loss term or a gradient norm is NaN or infinite; the update was not applied."""


def ensure_finite(values: Mapping[str, torch.Tensor]) -> None:
    """Raise :class:`NonFiniteLossError` naming the first non-finite entry of ``values``.

    One device sync for all of them: the names are looked at only when something is wrong.
    """
    if (
        torch.stack([v.detach().float().reshape(-1).sum() for v in values.values()])
        .isfinite()
        .all()
    ):
        return
    for name, value in values.items():
        if not torch.isfinite(value.detach()).all():
            raise NonFiniteLossError(f"{name} is {value.detach().float().mean().item()}")


def broadcast_group_flags(batch: TensorDictBase, group: str = GROUP) -> TensorDictBase:
    """Copy the root ``done``/``terminated`` of ``next`` into ``group`` (``objectives.flags``)."""
    return broadcast_root_flags(
        batch, (group, "reward"), {(group, "done"): "done", (group, "terminated"): "terminated"}
    )


class Recipe(abc.ABC):
    """An algorithm bound to an environment's specs."""

    name: str = "recipe"

    train_defaults: Mapping[str, Any] = {}
    """The recipe's own values for the :class:`~torchrl_cdc.training.TrainConfig` fields a
    config leaves at ``None`` (e.g. ``steps_per_batch``, how long each collection is)."""

    policy: TensorDictModuleBase
    """Greedy policy for evaluation (run it under ``ExplorationType.DETERMINISTIC``)."""

    collector_policy: TensorDictModuleBase
    """Exploratory policy for data collection."""

    @abc.abstractmethod
    def learn(self, batch: TensorDictBase) -> dict[str, float]:
        """Consume a freshly collected batch; return scalar training diagnostics."""

    def after_collection(self, frames: int) -> None:  # noqa: B027 (optional hook)
        """Hook called once per collected batch with the number of new frames."""

    @abc.abstractmethod
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume: networks, targets, optimisers, exploration, counters."""

    @abc.abstractmethod
    def load_state_dict(self, state: dict[str, Any]) -> None: ...


@dataclass
class OffPolicySchedule:
    """The paper's schedule (Section 4.2): an update of ``batch_size`` per ``frames_per_update``."""

    batch_size: int = 1024
    frames_per_update: int = 100
    buffer_size: int = 1_000_000
    warmup_frames: int = 10_000

    def validate(self) -> None:
        for name in ("batch_size", "frames_per_update", "buffer_size"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.warmup_frames < 0:
            raise ValueError(f"warmup_frames must be >= 0, got {self.warmup_frames}")


class OffPolicyRecipe(Recipe):
    """A recipe with a replay buffer and a frames-per-update schedule."""

    def __init__(self, schedule: OffPolicySchedule, device: torch.device | str = "cpu") -> None:
        schedule.validate()
        self.schedule = schedule
        self.device = torch.device(device)
        self.replay_buffer = TensorDictReplayBuffer(
            storage=LazyTensorStorage(schedule.buffer_size, device=self.device),
            sampler=RandomSampler(),
            batch_size=schedule.batch_size,
        )
        self.frames_seen = 0
        self.updates_done = 0

    @abc.abstractmethod
    def update(self, batch: TensorDictBase) -> dict[str, torch.Tensor]:
        """One gradient step (and target update) on a sampled batch; diagnostics as 0-d tensors."""

    def learn(self, batch: TensorDictBase) -> dict[str, float]:
        transitions = broadcast_group_flags(batch.select(*TRANSITION_KEYS).reshape(-1))
        self.replay_buffer.extend(transitions)
        self.frames_seen += transitions.numel()
        if self.frames_seen < self.schedule.warmup_frames:
            return {}
        due = self.frames_seen // self.schedule.frames_per_update - self.updates_done
        # The first update after warm-up would otherwise replay the whole warm-up backlog.
        if self.updates_done == 0:
            if self.frames_seen < self.schedule.frames_per_update:
                return {}  # a warm-up shorter than one update's frames: none is due yet
            self.updates_done = self.frames_seen // self.schedule.frames_per_update - 1
            due = 1
        info: dict[str, torch.Tensor] = {}
        for _ in range(max(due, 0)):
            info = self.update(self.replay_buffer.sample().to(self.device))
            self.updates_done += 1
        # Only the last update is reported, so only it pays a device-to-host sync.
        return {key: float(value) for key, value in info.items()}

    def counters(self) -> dict[str, int]:
        return {"frames_seen": self.frames_seen, "updates_done": self.updates_done}

    def load_counters(self, state: dict[str, int]) -> None:
        self.frames_seen = int(state["frames_seen"])
        self.updates_done = int(state["updates_done"])
