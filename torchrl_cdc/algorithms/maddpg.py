"""MADDPG baseline (Lowe et al., 2017) from TorchRL's ``DDPGLoss``.

Decentralised actors (one MLP shared by all agents, two hidden layers of 64, the same
``PolicyHead`` as CDC but fed the agent's own observation) and a centralised MLP critic over
all agents' observations and actions. Discrete actions use the straight-through
Gumbel-softmax, as in MADDPG. Optimisation and exploration are CDC's; the schedule is the
paper's (one update of 1024 per 100 frames, ten after every 1,000), where CDC's default makes four
of 512 after every 100 (``CDC_SCHEDULE``; the ``maddpg-4-updates-of-512-per-100-frames`` variant
of ``benchmarks/compare.py`` gives MADDPG that one). The loss is
``CDCLoss``, TorchRL's ``DDPGLoss`` with group keys and the 1e-3 penalty on the actor's squared
pre-activations that Lowe et al.'s code applies (``--action-penalty 0`` gives plain
``DDPGLoss``); nothing in it is specific to CDC's actor or critic.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torchrl.envs import EnvBase

from torchrl_cdc.algorithms.base import GroupSizes
from torchrl_cdc.algorithms.deterministic import (
    DeterministicActorCriticConfig,
    DeterministicActorCriticRecipe,
    make_ddpg_loss,
)
from torchrl_cdc.keys import AGENTS
from torchrl_cdc.modules import MLPCentralCritic, PolicyHead


@dataclass
class MADDPGConfig(DeterministicActorCriticConfig):
    hidden_sizes: tuple[int, ...] = (64, 64)


class MADDPGRecipe(DeterministicActorCriticRecipe):
    name = "maddpg"

    def __init__(
        self, env: EnvBase, config: MADDPGConfig, device: torch.device | str = "cpu"
    ) -> None:
        config.validate()
        device = torch.device(device)
        sizes = GroupSizes.of(env)
        actor = PolicyHead(
            sizes.observation_dim, sizes.action_spec, config.hidden_sizes, in_key=AGENTS.observation
        ).to(device)
        critic = MLPCentralCritic(
            sizes.observation_dim, sizes.action_dim, sizes.n_agents, config.hidden_sizes
        )
        loss = make_ddpg_loss(actor, critic.to(device), config)
        super().__init__(actor, loss, sizes.action_spec, actor.is_discrete, config, device)
