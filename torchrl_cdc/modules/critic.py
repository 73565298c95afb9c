"""Centralised critics: the paper's recurrent critic (Eq. 8) and an MLP ablation.

``RecurrentCentralCritic`` treats the agents' ``(o_i, a_i)`` pairs as a sequence,
``z_i = LSTM((o_i, a_i) | z_{i-1})``, and reads ``Q = phi_Q(z_N)`` from the last hidden state, so
one set of parameters serves any team size. The team value is broadcast to every agent, so the
output ``("agents", "state_action_value")`` has the shape of the per-agent reward ``(..., N, 1)``.

By default each ``(o_i, a_i)`` is first encoded by ``Linear + ReLU`` and ``Q`` is read from
``z_N`` by one ``Linear`` (``input_encoder=True, head_sizes=()``). The paper specifies only the
LSTM; fed raw, the observation's unbounded coordinates drive the LSTM's sigmoid and tanh
gates, and a Tanh MLP head compresses the value's range. ``input_encoder=False,
head_sizes=(64,)`` gives the earlier raw-input critic.

``MLPCentralCritic`` concatenates all agents' observations and actions (fixed ``N``): the
"traditional critic" of the paper's ablation study (Section 4.5).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import nn
from torchrl.modules import MLP

from torchrl_cdc.keys import AGENTS
from torchrl_cdc.modules.precision import in_float32


def check_pairs(
    observation: torch.Tensor, action: torch.Tensor, observation_dim: int, action_dim: int
) -> None:
    """Refuse inputs of other sizes than the critic was built for: a swapped split of the same
    total would otherwise run and mean something else."""
    if observation.shape[-1] != observation_dim or action.shape[-1] != action_dim:
        raise ValueError(
            f"the critic was built for observations of {observation_dim} and actions of "
            f"{action_dim} per agent, got shapes {tuple(observation.shape)} and "
            f"{tuple(action.shape)} (discrete actions go in one-hot, not as categorical indices)"
        )
    if observation.shape[:-1] != action.shape[:-1]:
        raise ValueError(
            f"observations {tuple(observation.shape)} and actions {tuple(action.shape)} differ "
            "in their batch or agent dimensions"
        )


class RecurrentQNetwork(nn.Module):
    """``Q(o_1..o_N, a_1..a_N) = phi_Q(z_N)`` with an LSTM over the agent sequence."""

    def __init__(
        self,
        observation_dim: int,
        action_dim: int,
        hidden_size: int = 64,
        head_sizes: Sequence[int] = (),
        shuffle_agents: bool = False,
        input_encoder: bool = True,
    ) -> None:
        super().__init__()
        self.observation_dim, self.action_dim = observation_dim, action_dim
        pair_dim = observation_dim + action_dim
        self.encoder = (
            nn.Sequential(nn.Linear(pair_dim, hidden_size), nn.ReLU())
            if input_encoder
            else nn.Identity()
        )
        self.lstm = nn.LSTM(
            hidden_size if input_encoder else pair_dim, hidden_size, batch_first=True
        )
        self.head = MLP(in_features=hidden_size, out_features=1, num_cells=list(head_sizes))
        # Shuffling is a training-time regulariser against a fixed agent order; evaluation is
        # deterministic.
        self.shuffle_agents = shuffle_agents

    def forward(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        check_pairs(observation, action, self.observation_dim, self.action_dim)
        pairs = torch.cat([observation, action.to(observation.dtype)], dim=-1)
        batch_shape, n_agents = pairs.shape[:-2], pairs.shape[-2]
        sequence = self.encoder(pairs.reshape(-1, n_agents, pairs.shape[-1]))
        if self.shuffle_agents and self.training:
            sequence = sequence[:, torch.randperm(n_agents, device=sequence.device)]
        _, (last_hidden, _) = self.lstm(sequence)
        value = in_float32(self.head, last_hidden[-1]).reshape(*batch_shape, 1, 1)
        return value.expand(*batch_shape, n_agents, 1)


class MLPQNetwork(nn.Module):
    """Ablation critic: an MLP over the concatenation of every agent's ``(o_i, a_i)``."""

    def __init__(
        self,
        observation_dim: int,
        action_dim: int,
        n_agents: int,
        hidden_sizes: Sequence[int] = (64, 64),
    ) -> None:
        super().__init__()
        self.n_agents = n_agents
        self.observation_dim, self.action_dim = observation_dim, action_dim
        self.net = MLP(
            in_features=n_agents * (observation_dim + action_dim),
            out_features=1,
            num_cells=list(hidden_sizes),
        )

    def forward(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        if observation.shape[-2] != self.n_agents:
            raise ValueError(
                f"MLPQNetwork was built for {self.n_agents} agents, got {observation.shape[-2]}"
            )
        check_pairs(observation, action, self.observation_dim, self.action_dim)
        pairs = torch.cat([observation, action.to(observation.dtype)], dim=-1)
        value = self.net(pairs.flatten(-2, -1)).unsqueeze(-2)
        return value.expand(*pairs.shape[:-2], self.n_agents, 1)


class RecurrentCentralCritic(TensorDictModule):
    """TensorDictModule of :class:`RecurrentQNetwork` (paper Eq. 8)."""

    def __init__(
        self,
        observation_dim: int,
        action_dim: int,
        hidden_size: int = 64,
        head_sizes: Sequence[int] = (),
        *,
        shuffle_agents: bool = False,
        input_encoder: bool = True,
        in_keys: Sequence[NestedKey] = (AGENTS.observation, AGENTS.action),
        out_key: NestedKey = AGENTS.state_action_value,
    ) -> None:
        super().__init__(
            RecurrentQNetwork(
                observation_dim, action_dim, hidden_size, head_sizes, shuffle_agents, input_encoder
            ),
            in_keys=list(in_keys),
            out_keys=[out_key],
        )


class MLPCentralCritic(TensorDictModule):
    """TensorDictModule of :class:`MLPQNetwork` (the paper's feed-forward critic ablation)."""

    def __init__(
        self,
        observation_dim: int,
        action_dim: int,
        n_agents: int,
        hidden_sizes: Sequence[int] = (64, 64),
        *,
        in_keys: Sequence[NestedKey] = (AGENTS.observation, AGENTS.action),
        out_key: NestedKey = AGENTS.state_action_value,
    ) -> None:
        super().__init__(
            MLPQNetwork(observation_dim, action_dim, n_agents, hidden_sizes),
            in_keys=list(in_keys),
            out_keys=[out_key],
        )
