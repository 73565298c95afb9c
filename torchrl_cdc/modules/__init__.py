"""Building blocks of CDC: heat kernel, message weighting, graph builder, policy and critics."""

from torchrl_cdc.modules.actor import CDCActor
from torchrl_cdc.modules.attention import (
    WEIGHTINGS,
    HeatKernelAttention,
    MessageWeighting,
)
from torchrl_cdc.modules.critic import (
    MLPCentralCritic,
    MLPQNetwork,
    RecurrentCentralCritic,
    RecurrentQNetwork,
)
from torchrl_cdc.modules.graph_builder import GraphBuilder, PairwiseGraph
from torchrl_cdc.modules.heat_kernel import (
    DEFAULT_DELTA,
    DEFAULT_TIME_STEP,
    default_times,
    fixed_time_heat_kernel,
    normalized_laplacian,
    stable_heat_kernel,
)
from torchrl_cdc.modules.policy_head import PolicyHead

__all__ = [
    "DEFAULT_DELTA",
    "DEFAULT_TIME_STEP",
    "WEIGHTINGS",
    "HeatKernelAttention",
    "MessageWeighting",
    "default_times",
    "fixed_time_heat_kernel",
    "normalized_laplacian",
    "stable_heat_kernel",
    "CDCActor",
    "GraphBuilder",
    "PairwiseGraph",
    "PolicyHead",
    "RecurrentCentralCritic",
    "RecurrentQNetwork",
    "MLPCentralCritic",
    "MLPQNetwork",
]
