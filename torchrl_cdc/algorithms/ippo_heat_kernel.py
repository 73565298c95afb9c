"""IPPO whose policy communicates through CDC's heat-kernel attention (paper Eqs. 1-7 in PPO).

A reuse example of :class:`~torchrl_cdc.modules.HeatKernelAttention` outside CDC: the policy of
:class:`~torchrl_cdc.algorithms.IPPORecipe` (TorchRL's ``IPPOLoss``, GAE, ``ProbabilisticActor``
with a ``TanhNormal``) with its per-agent MLP replaced by

1. :class:`~torchrl_cdc.modules.GraphBuilder` (Eqs. 1-2): observations -> pairwise messages
   ``c_uv`` and connectivity strengths ``s_uv``;
2. :class:`~torchrl_cdc.modules.HeatKernelAttention` (Eqs. 3-6): ``m_u = sum_v H_uv c_uv`` with
   ``H`` the stable heat kernel of the strengths;
3. a per-agent MLP (IPPO's, two hidden layers of 64 with tanh) from ``m_u`` to the action
   distribution's parameters (``loc``/``scale``, or logits for discrete actions), as Eq. 7
   maps ``m_u`` to the action.

Everything else, the critic included (each agent's value from its own observation), is plain
IPPO's, so a comparison with ``ippo`` isolates the communication layer. All parameters are
shared by the agents and act per agent or per pair, so the policy runs with any team size.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict.nn import (
    NormalParamExtractor,
    TensorDictModule,
    TensorDictModuleBase,
    TensorDictSequential,
)
from tensordict.utils import NestedKey
from torchrl.modules import MLP

from torchrl_cdc.algorithms.communication import CommunicationConfig
from torchrl_cdc.algorithms.ippo import IPPOConfig, IPPORecipe
from torchrl_cdc.keys import AGENTS
from torchrl_cdc.modules import GraphBuilder, HeatKernelAttention


@dataclass
class IPPOHeatKernelConfig(CommunicationConfig, IPPOConfig):
    """IPPO's hyperparameters plus the communication layer's (CDC's defaults).

    ``hidden_sizes`` sizes the graph builder's ``phi_c`` and the action MLP alike.
    """


class IPPOHeatKernelRecipe(IPPORecipe):
    """IPPO with a GraphBuilder -> HeatKernelAttention -> MLP policy; IPPO's critic."""

    name = "ippo_heat_kernel"

    def policy_backbone(
        self, observation_dim: int, n_agents: int, outputs: int, out_keys: list[NestedKey]
    ) -> TensorDictModuleBase:
        config = self.config
        graph = GraphBuilder(
            observation_dim,
            config.message_dim,
            config.hidden_sizes,
            strength_hidden_sizes=config.strength_hidden_sizes,
            in_key=AGENTS.observation,
            out_keys=(AGENTS.pairwise_message, AGENTS.connectivity),
        )
        attention = HeatKernelAttention(
            config.weighting,
            in_keys=(AGENTS.pairwise_message, AGENTS.connectivity),
            out_keys=(AGENTS.message,),
            **config.weighting_kwargs(),
        )
        head: torch.nn.Module = MLP(
            in_features=config.message_dim,
            out_features=outputs,
            num_cells=list(config.hidden_sizes),
            activation_class=torch.nn.Tanh,
        )
        if len(out_keys) == 2:
            head = torch.nn.Sequential(head, NormalParamExtractor())
        # Only the distribution's parameters leave the module: the (N, N, F) pairwise messages
        # would otherwise be stored in every collected batch.
        return TensorDictSequential(
            graph,
            attention,
            TensorDictModule(head, in_keys=[AGENTS.message], out_keys=out_keys),
            selected_out_keys=list(out_keys),
        ).to(self.device)
