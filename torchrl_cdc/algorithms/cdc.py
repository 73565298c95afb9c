"""The CDC recipe: actor, recurrent critic, ``CDCLoss``, exploration and update schedule.

Defaults are the paper's (Section 4.2) except in four places: phi_s (Eq. 2) is one linear layer on
``c_uv`` (``strength_hidden_sizes=()``; the paper's text gives two hidden layers); the critic
encodes each ``(o_i, a_i)`` with ``Linear + ReLU`` before its LSTM and reads Q with one ``Linear``
(``critic_encoder``, ``critic_head_sizes``); the stable-time grid (Eq. 5), whose spacing the paper
does not give, is 0.2 (``time_step``); and the schedule is four updates of batch 512 after every
100 new transitions (``CDC_SCHEDULE``; the paper's, one of 1024, is ``OffPolicySchedule()``). The
rest as the paper: two hidden layers of 64 units elsewhere, an LSTM critic with 64 units, Adam with
learning rates 1e-4 (actor) and 1e-3 (critic), gamma = 0.95, tau = 0.01, a replay buffer of 1e6
transitions, 100 new transitions per collection (``train_defaults``: 100 environments x 1 step),
and heat-kernel stable time threshold delta = 0.05. The actor loss also carries MADDPG's penalty
of 1e-3 on the squared pre-activations (see ``DeterministicActorCriticConfig.action_penalty``).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, ClassVar

import torch
from torchrl.envs import EnvBase

from torchrl_cdc.algorithms.base import GroupSizes, OffPolicySchedule
from torchrl_cdc.algorithms.communication import CommunicationConfig
from torchrl_cdc.algorithms.deterministic import (
    DeterministicActorCriticConfig,
    DeterministicActorCriticRecipe,
    make_ddpg_loss,
)
from torchrl_cdc.modules import CDCActor, MLPCentralCritic, RecurrentCentralCritic

CRITICS = ("lstm", "mlp")
# Twice the paper's samples per frame, in four updates of half its batch. On Line N = 4 (2.5M
# frames) it reached success 0.98 and 1.00 (seeds 0, 1) where the paper's schedule stalls at
# 0.34 +- 0.11 (3 seeds) and two updates of 1024 reach 0.83: more, smaller steps per frame.
CDC_SCHEDULE = OffPolicySchedule(batch_size=512, frames_per_update=25)


@dataclass
class CDCConfig(CommunicationConfig, DeterministicActorCriticConfig):
    """Hyperparameters of CDC; every field is a command-line flag of ``examples/train_cdc.py``."""

    schedule: OffPolicySchedule = field(default_factory=lambda: replace(CDC_SCHEDULE))
    hidden_sizes: tuple[int, ...] = (64, 64)
    critic: str = "lstm"
    critic_hidden: int = 64
    # The LSTM critic's Linear + ReLU encoder of each (o_i, a_i) and its Q head's hidden layers.
    critic_encoder: bool = True
    critic_head_sizes: tuple[int, ...] = ()
    shuffle_agents: bool = False
    directed_messages: bool = False
    policy_sees_observation: bool = False
    # What a run saved before these fields existed was trained with, so it loads as it was.
    LEGACY_VALUES: ClassVar[dict[str, Any]] = {
        **CommunicationConfig.LEGACY_VALUES,
        "critic_encoder": False,
        "critic_head_sizes": (64,),
    }

    def unused_settings(self) -> dict[str, str]:
        unused = super().unused_settings()
        if self.critic == "mlp":
            for name in ("critic_hidden", "critic_encoder", "critic_head_sizes", "shuffle_agents"):
                unused[name] = "the MLP critic has the actor's hidden_sizes and no LSTM"
        return unused

    def validate(self) -> None:
        super().validate()
        if self.critic not in CRITICS:
            raise ValueError(f"critic must be one of {CRITICS}, got {self.critic!r}")
        if self.critic_hidden <= 0:
            raise ValueError(f"critic_hidden must be positive, got {self.critic_hidden}")
        for name in ("hidden_sizes", "critic_head_sizes"):
            if any(size <= 0 for size in getattr(self, name)):
                raise ValueError(f"{name} must be positive sizes, got {getattr(self, name)}")


class CDCRecipe(DeterministicActorCriticRecipe):
    """CDC for the ``"agents"`` group of a VMAS or PettingZoo env."""

    name = "cdc"
    # Learn after every 100 new frames (100 envs x 1 step; CDC_SCHEDULE then makes four
    # updates), not after every 1,000: each update sees a buffer one collection step fresher.
    # On Formation N = 4 (2.5M frames, one update per 100 frames against 10 per 1,000) it
    # lifted the seed that failed with 10 per 1,000 from success 0 to 0.85.
    train_defaults = {"steps_per_batch": 1}

    def __init__(self, env: EnvBase, config: CDCConfig, device: torch.device | str = "cpu") -> None:
        config.validate()
        device = torch.device(device)
        sizes = GroupSizes.of(env)
        actor = CDCActor(
            sizes.observation_dim,
            sizes.action_spec,
            message_dim=config.message_dim,
            hidden_sizes=config.hidden_sizes,
            strength_hidden_sizes=config.strength_hidden_sizes,
            weighting=config.weighting,
            directed_messages=config.directed_messages,
            policy_sees_observation=config.policy_sees_observation,
            **config.weighting_kwargs(),
        ).to(device)
        if config.critic == "lstm":
            critic = RecurrentCentralCritic(
                sizes.observation_dim,
                sizes.action_dim,
                config.critic_hidden,
                config.critic_head_sizes,
                shuffle_agents=config.shuffle_agents,
                input_encoder=config.critic_encoder,
            )
        else:
            critic = MLPCentralCritic(
                sizes.observation_dim, sizes.action_dim, sizes.n_agents, config.hidden_sizes
            )
        self.critic = critic.to(device)
        loss = make_ddpg_loss(actor, self.critic, config)
        super().__init__(actor, loss, sizes.action_spec, actor.is_discrete, config, device)
