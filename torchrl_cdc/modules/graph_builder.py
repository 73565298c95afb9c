"""Communication-graph builder: pairwise messages and connectivity strengths.

Implements the paper's Eq. 1 and Eq. 2 (Section 3.2):

* Eq. 1: ``c_uv = c_vu = phi_c(o_u, o_v)``, a symmetric local message for every pair of agents;
* Eq. 2: ``s_uv = s_vu = sigmoid(phi_s(c_uv))``, the edge weight of the communication graph.

Symmetry is exact: ``phi_c`` is applied to both orderings of the pair and the two results are
averaged. Self-loops are left out of ``S`` by default (its diagonal is zero), while the self
message ``c_uu = phi_c(o_u, o_u)`` is still produced, because Eq. 7's sum runs over all ``v``.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import nn
from torchrl.modules import MLP


class PairwiseGraph(nn.Module):
    """Maps per-agent observations ``(..., N, obs)`` to ``c (..., N, N, F)`` and ``s (..., N, N)``."""

    def __init__(
        self,
        observation_dim: int,
        message_dim: int = 64,
        hidden_sizes: Sequence[int] = (64, 64),
        activation: type[nn.Module] = nn.ReLU,
        self_loops: bool = False,
    ) -> None:
        super().__init__()
        if observation_dim <= 0 or message_dim <= 0:
            raise ValueError(
                f"observation_dim and message_dim must be positive, got {observation_dim}, {message_dim}"
            )
        self.observation_dim = observation_dim
        self.message_dim = message_dim
        self.self_loops = self_loops
        self.message_net = MLP(
            in_features=2 * observation_dim,
            out_features=message_dim,
            num_cells=list(hidden_sizes),
            activation_class=activation,
        )
        self.strength_net = MLP(
            in_features=message_dim,
            out_features=1,
            num_cells=list(hidden_sizes),
            activation_class=activation,
        )

    def forward(self, observation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if observation.shape[-1] != self.observation_dim:
            raise ValueError(
                f"expected observations with last dimension {self.observation_dim}, "
                f"got shape {tuple(observation.shape)}"
            )
        n_agents = observation.shape[-2]
        receiver = observation.unsqueeze(-2).expand(*observation.shape[:-1], n_agents, -1)
        sender = receiver.transpose(-2, -3)
        ordered = self.message_net(torch.cat([receiver, sender], dim=-1))
        messages = 0.5 * (ordered + ordered.transpose(-2, -3))
        strength = torch.sigmoid(self.strength_net(messages)).squeeze(-1)
        if not self.self_loops:
            eye = torch.eye(n_agents, dtype=torch.bool, device=strength.device)
            strength = strength.masked_fill(eye, 0.0)
        return messages, strength


class GraphBuilder(TensorDictModule):
    """TensorDictModule wrapper of :class:`PairwiseGraph` (paper Eqs. 1-2).

    Reads ``("agents", "observation")`` and writes ``("agents", "pairwise_message")`` and
    ``("agents", "connectivity")`` by default.
    """

    def __init__(
        self,
        observation_dim: int,
        message_dim: int = 64,
        hidden_sizes: Sequence[int] = (64, 64),
        *,
        activation: type[nn.Module] = nn.ReLU,
        self_loops: bool = False,
        in_key: NestedKey = ("agents", "observation"),
        out_keys: Sequence[NestedKey] = (
            ("agents", "pairwise_message"),
            ("agents", "connectivity"),
        ),
    ) -> None:
        super().__init__(
            PairwiseGraph(observation_dim, message_dim, hidden_sizes, activation, self_loops),
            in_keys=[in_key],
            out_keys=list(out_keys),
        )
