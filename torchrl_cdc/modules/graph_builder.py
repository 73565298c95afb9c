"""Communication-graph builder: pairwise messages and connectivity strengths.

Implements the paper's Eq. 1 and Eq. 2 (Section 3.2):

* Eq. 1: ``c_uv = c_vu = phi_c(o_u, o_v)``, a symmetric local message for every pair of agents;
* Eq. 2: ``s_uv = s_vu = sigmoid(phi_s(c_uv))``, the edge weight of the communication graph.

``phi_s`` is one linear layer on ``c_uv`` by default (``strength_hidden_sizes=()``); the paper
gives the graph-generation modules two hidden layers of 64, which ``strength_hidden_sizes=(64,
64)`` restores. With ``phi_c`` already two layers deep, the linear read-out keeps the strength a
direct function of the message; on the paper's update schedule CDC leaves Formation's plateau
far earlier with it, on the default four updates of 512 the two depths learn alike so far (the
README's "beyond the paper" list).

Symmetry is exact: ``phi_c`` pools both orderings of the pair at its first hidden layer (see
:class:`PairwiseGraph`). Self-loops are left out of ``S`` by default (its diagonal is zero), while
the self message ``c_uu = phi_c(o_u, o_u)`` is still produced, because Eq. 6's sum runs over all
``v``.

``directed=True`` is a variant outside the paper: ``c_uv = phi_c(o_u, o_v)`` with ``u`` the
receiver, as in a message-passing GNN, so an agent can tell the direction of each sender.
``S`` is still symmetric (the mean of both directions' strengths).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import nn
from torchrl.modules import MLP

from torchrl_cdc.keys import AGENTS
from torchrl_cdc.modules.pairs import unordered_pairs
from torchrl_cdc.modules.precision import in_float32


class PairwiseGraph(nn.Module):
    """Maps per-agent observations ``(..., N, obs)`` to ``c (..., N, N, F)`` and ``s (..., N, N)``.

    ``phi_c`` is symmetric by construction: its first hidden layer pools both orderings of the
    pair, ``h_uv = act(A o_u + B o_v + b) + act(A o_v + B o_u + b)``, and the remaining layers map
    ``h_uv`` to ``c_uv``. Pooling at the first layer (rather than averaging two full forward
    passes) lets the deeper layers run once per unordered pair, ``N (N + 1) / 2`` rows instead
    of ``N^2``, and ``phi_s`` only on the ``N (N - 1) / 2`` off-diagonal pairs; this halves the
    cost of the graph builder, which dominates a CDC update.
    """

    def __init__(
        self,
        observation_dim: int,
        message_dim: int = 64,
        hidden_sizes: Sequence[int] = (64, 64),
        activation: type[nn.Module] = nn.ReLU,
        self_loops: bool = False,
        directed: bool = False,
        strength_hidden_sizes: Sequence[int] = (),
    ) -> None:
        super().__init__()
        if observation_dim <= 0 or message_dim <= 0:
            raise ValueError(
                "observation_dim and message_dim must be positive, "
                f"got {observation_dim}, {message_dim}"
            )
        if not hidden_sizes:
            raise ValueError("hidden_sizes needs at least one layer")
        self.observation_dim = observation_dim
        self.message_dim = message_dim
        self.self_loops = self_loops
        self.directed = directed
        first = hidden_sizes[0]
        self.receiver_layer = nn.Linear(observation_dim, first)
        self.sender_layer = nn.Linear(observation_dim, first, bias=False)
        self.first_activation = activation()
        self.message_net = MLP(
            in_features=first,
            out_features=message_dim,
            num_cells=list(hidden_sizes[1:]),
            activation_class=activation,
        )
        self.strength_net = MLP(
            in_features=message_dim,
            out_features=1,
            num_cells=list(strength_hidden_sizes),
            activation_class=activation,
        )

    def forward(self, observation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if observation.shape[-1] != self.observation_dim:
            raise ValueError(
                f"expected observations with last dimension {self.observation_dim}, "
                f"got shape {tuple(observation.shape)}"
            )
        if self.directed:
            return self._directed(observation)
        n_agents = observation.shape[-2]
        rows, cols, position = unordered_pairs(n_agents, observation.device)
        as_receiver = self.receiver_layer(observation)
        as_sender = self.sender_layer(observation)
        # index_select, not advanced indexing: its backward (index_add) is several times faster.
        pooled = self.first_activation(
            as_receiver.index_select(-2, rows) + as_sender.index_select(-2, cols)
        ) + self.first_activation(
            as_receiver.index_select(-2, cols) + as_sender.index_select(-2, rows)
        )
        pair_messages = self.message_net(pooled)
        flat_position = position.reshape(-1)
        messages = pair_messages.index_select(-2, flat_position).unflatten(-2, (n_agents, n_agents))
        if self.self_loops:
            pair_strength = torch.sigmoid(in_float32(self.strength_net, pair_messages)).squeeze(-1)
        else:
            # The diagonal pairs come first; their strength is 0.
            off_strength = torch.sigmoid(
                in_float32(self.strength_net, pair_messages[..., n_agents:, :])
            ).squeeze(-1)
            pair_strength = torch.cat(
                [off_strength.new_zeros(*off_strength.shape[:-1], n_agents), off_strength], -1
            )
        strength = pair_strength.index_select(-1, flat_position).unflatten(-1, (n_agents, n_agents))
        return messages, strength

    def _directed(self, observation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        # c_uv = phi_c(o_u, o_v) with u the receiver, so c_uv != c_vu; S stays symmetric (the
        # Laplacian needs it) as the mean of both directions' strengths.
        hidden = self.first_activation(
            self.receiver_layer(observation).unsqueeze(-2)
            + self.sender_layer(observation).unsqueeze(-3)
        )
        messages = self.message_net(hidden)
        directed_strength = torch.sigmoid(in_float32(self.strength_net, messages)).squeeze(-1)
        strength = 0.5 * (directed_strength + directed_strength.transpose(-1, -2))
        if not self.self_loops:
            strength = strength * (1 - torch.eye(strength.shape[-1], device=strength.device))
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
        directed: bool = False,
        strength_hidden_sizes: Sequence[int] = (),
        in_key: NestedKey = AGENTS.observation,
        out_keys: Sequence[NestedKey] = (
            AGENTS.pairwise_message,
            AGENTS.connectivity,
        ),
    ) -> None:
        super().__init__(
            PairwiseGraph(
                observation_dim,
                message_dim,
                hidden_sizes,
                activation,
                self_loops,
                directed,
                strength_hidden_sizes,
            ),
            in_keys=[in_key],
            out_keys=list(out_keys),
        )
