"""Algorithm recipes (layer 2): each builds policy, loss, exploration and schedule for an env."""

from __future__ import annotations

from dataclasses import dataclass

from torchrl_cdc.algorithms.base import (
    NonFiniteLossError,
    OffPolicyRecipe,
    OffPolicySchedule,
    Recipe,
)
from torchrl_cdc.algorithms.cdc import CDC_SCHEDULE, CDCConfig, CDCRecipe
from torchrl_cdc.algorithms.communication import CommunicationConfig
from torchrl_cdc.algorithms.ippo import IPPOConfig, IPPORecipe
from torchrl_cdc.algorithms.ippo_heat_kernel import IPPOHeatKernelConfig, IPPOHeatKernelRecipe
from torchrl_cdc.algorithms.maddpg import MADDPGConfig, MADDPGRecipe


@dataclass(frozen=True)
class AlgorithmSpec:
    config_cls: type
    recipe_cls: type


ALGORITHMS: dict[str, AlgorithmSpec] = {
    "cdc": AlgorithmSpec(CDCConfig, CDCRecipe),
    "maddpg": AlgorithmSpec(MADDPGConfig, MADDPGRecipe),
    "ippo": AlgorithmSpec(IPPOConfig, IPPORecipe),
    "ippo_heat_kernel": AlgorithmSpec(IPPOHeatKernelConfig, IPPOHeatKernelRecipe),
}

__all__ = [
    "ALGORITHMS",
    "AlgorithmSpec",
    "CDC_SCHEDULE",
    "CDCConfig",
    "CDCRecipe",
    "CommunicationConfig",
    "IPPOConfig",
    "IPPORecipe",
    "IPPOHeatKernelConfig",
    "IPPOHeatKernelRecipe",
    "MADDPGConfig",
    "MADDPGRecipe",
    "NonFiniteLossError",
    "OffPolicyRecipe",
    "OffPolicySchedule",
    "Recipe",
]
