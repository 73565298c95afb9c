"""IPPO baseline (de Witt et al., 2020) from TorchRL's own ``IPPOLoss`` with GAE.

Each agent's policy and value function see only its own observation; parameters are shared by
the agents (MLPs with two hidden layers of 64, TorchRL's ``MultiAgentMLP``). Continuous actions
use a ``TanhNormal`` bounded to the action spec, discrete ones a one-hot categorical. The
collected batch is reused for ``epochs`` passes of minibatches, as in TorchRL's multi-agent
PPO example.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.data import (
    Bounded,
    LazyTensorStorage,
    OneHot,
    TensorDictReplayBuffer,
)
from torchrl.data.replay_buffers import SamplerWithoutReplacement
from torchrl.envs import EnvBase
from torchrl.modules import MultiAgentMLP, OneHotCategorical, ProbabilisticActor, TanhNormal
from torchrl.objectives import ValueEstimators
from torchrl.objectives.multiagent import IPPOLoss

from torchrl_cdc.algorithms.base import GroupSizes, Recipe, broadcast_group_flags, ensure_finite
from torchrl_cdc.keys import AGENTS
from torchrl_cdc.modules.policy_head import per_agent_bounds

# Where TorchRL's IPPOLoss finds each entry of the agent group, for ``IPPOLoss.set_keys``.
IPPO_LOSS_KEYS: dict[str, NestedKey] = {
    "reward": AGENTS.reward,
    "action": AGENTS.action,
    "sample_log_prob": AGENTS("action_log_prob"),
    "value": AGENTS("state_value"),
    "done": AGENTS.done,
    "terminated": AGENTS.terminated,
}


@dataclass
class IPPOConfig:
    hidden_sizes: tuple[int, ...] = (64, 64)
    lr: float = 3e-4
    gamma: float = 0.95
    lmbda: float = 0.9
    clip_epsilon: float = 0.2
    entropy_coeff: float = 1e-4
    epochs: int = 10
    minibatch_size: int = 400
    max_grad_norm: float = 1.0
    # Off by default so that the committed IPPO grid stays reproducible; on Navigation N = 10
    # IPPO diverges without it (benchmarks/results, variant ippo-norm-adv).
    normalize_advantage: bool = False

    def unused_settings(self) -> dict[str, str]:
        """Settings these others leave without effect, each with why (none here)."""
        return {}

    def validate(self) -> None:
        if self.epochs <= 0 or self.minibatch_size <= 0:
            raise ValueError("epochs and minibatch_size must be positive")
        if self.lr <= 0 or not 0 <= self.gamma <= 1 or not 0 <= self.lmbda <= 1:
            raise ValueError("need lr > 0 and gamma, lmbda in [0, 1]")
        if not 0 < self.clip_epsilon < 1:
            # 1 or more clamps the ratio to a bound at or below 0 (a NaN loss); below 0 the
            # clamp's bounds are inverted.
            raise ValueError(f"clip_epsilon must be in (0, 1), got {self.clip_epsilon}")
        if not self.max_grad_norm > 0:
            raise ValueError(
                f"max_grad_norm must be positive (inf turns clipping off), got {self.max_grad_norm}"
            )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class IPPORecipe(Recipe):
    name = "ippo"
    LOSS_TERMS = ("loss_objective", "loss_critic", "loss_entropy")
    # PPO wants longer rollouts than the off-policy schedule: 100 envs x 60 steps per batch.
    train_defaults = {"steps_per_batch": 60}

    def __init__(
        self, env: EnvBase, config: IPPOConfig, device: torch.device | str = "cpu"
    ) -> None:
        config.validate()
        self.config = config
        self.device = torch.device(device)
        sizes = GroupSizes.of(env)
        self.policy = self._make_policy(sizes)
        self.collector_policy = self.policy
        critic = TensorDictModule(
            self.agent_mlp(sizes.observation_dim, sizes.n_agents, 1),
            in_keys=[AGENTS.observation],
            out_keys=[AGENTS("state_value")],
        )
        self.loss_module = self._make_loss(critic)
        self.optimizer = torch.optim.Adam(self.loss_module.parameters(), lr=config.lr)
        self.frames_seen = 0
        self.updates_done = 0

    def _make_policy(self, sizes: GroupSizes) -> ProbabilisticActor:
        """A one-hot categorical on logits for discrete actions, else a ``TanhNormal`` bounded
        to the action spec; the network is :meth:`policy_backbone`'s."""
        action_spec = sizes.action_spec
        discrete = isinstance(action_spec, OneHot)
        if not discrete and not isinstance(action_spec, Bounded):
            raise ValueError(f"IPPO supports Bounded or OneHot action specs, got {action_spec}")
        if discrete:
            backbone = self.policy_backbone(
                sizes.observation_dim, sizes.n_agents, sizes.action_dim, [AGENTS.logits]
            )
            return ProbabilisticActor(
                backbone,
                in_keys={"logits": AGENTS.logits},
                out_keys=[AGENTS.action],
                distribution_class=OneHotCategorical,
                return_log_prob=True,
            )
        low, high = per_agent_bounds(action_spec)
        backbone = self.policy_backbone(
            sizes.observation_dim,
            sizes.n_agents,
            2 * sizes.action_dim,
            [AGENTS("loc"), AGENTS("scale")],
        )
        return ProbabilisticActor(
            backbone,
            in_keys=[AGENTS("loc"), AGENTS("scale")],
            out_keys=[AGENTS.action],
            distribution_class=TanhNormal,
            distribution_kwargs={"low": low.to(self.device), "high": high.to(self.device)},
            return_log_prob=True,
        )

    def _make_loss(self, critic: TensorDictModule) -> IPPOLoss:
        """TorchRL's ``IPPOLoss`` on the group's keys, with GAE."""
        config = self.config
        loss_module = IPPOLoss(
            self.policy,
            critic,
            clip_epsilon=config.clip_epsilon,
            entropy_coeff=config.entropy_coeff,
            normalize_advantage=config.normalize_advantage,
        )
        loss_module.set_keys(**IPPO_LOSS_KEYS)
        loss_module.make_value_estimator(
            ValueEstimators.GAE, gamma=config.gamma, lmbda=config.lmbda
        )
        return loss_module

    def agent_mlp(self, observation_dim: int, n_agents: int, outputs: int) -> MultiAgentMLP:
        """A per-agent MLP on each agent's own observation, parameters shared by the agents."""
        return MultiAgentMLP(
            n_agent_inputs=observation_dim,
            n_agent_outputs=outputs,
            n_agents=n_agents,
            centralized=False,
            share_params=True,
            num_cells=list(self.config.hidden_sizes),
            device=self.device,
        )

    def policy_backbone(
        self, observation_dim: int, n_agents: int, outputs: int, out_keys: list[NestedKey]
    ) -> TensorDictModuleBase:
        """The policy network: reads ``("agents", "observation")``, writes ``out_keys``.

        ``out_keys`` is ``[logits]`` (discrete, ``outputs`` = number of actions) or
        ``[loc, scale]`` (continuous, ``outputs`` = twice the action size, split by
        ``NormalParamExtractor``). Subclasses override it to change the policy's architecture.
        """
        network = self.agent_mlp(observation_dim, n_agents, outputs)
        if len(out_keys) == 2:
            network = torch.nn.Sequential(network, NormalParamExtractor())
        return TensorDictModule(network, in_keys=[AGENTS.observation], out_keys=out_keys)

    def learn(self, batch: TensorDictBase) -> dict[str, float]:
        batch = broadcast_group_flags(batch.to(self.device))
        with torch.no_grad():
            self.loss_module.value_estimator(
                batch,
                params=self.loss_module.critic_network_params,
                target_params=self.loss_module.target_critic_network_params,
            )
        flat = batch.reshape(-1)
        self.frames_seen += flat.numel()
        buffer = TensorDictReplayBuffer(
            storage=LazyTensorStorage(flat.numel(), device=self.device),
            # drop_last: each epoch is one pass over a fresh permutation, also when the batch
            # is not a multiple of the minibatch (the leftover would open the next epoch).
            sampler=SamplerWithoutReplacement(drop_last=True),
            batch_size=min(self.config.minibatch_size, flat.numel()),
        )
        buffer.extend(flat)
        info: dict[str, float] = {}
        for _ in range(self.config.epochs):
            for _ in range(max(flat.numel() // buffer.batch_size, 1)):
                losses = self.loss_module(buffer.sample())
                total = sum(losses[key] for key in self.LOSS_TERMS)
                self.optimizer.zero_grad(set_to_none=True)
                total.backward()
                grad_norm = torch.nn.utils.clip_grad_norm_(
                    self.loss_module.parameters(), self.config.max_grad_norm
                )
                ensure_finite({**{k: losses[k] for k in self.LOSS_TERMS}, "grad_norm": grad_norm})
                self.optimizer.step()
                self.updates_done += 1
        for key in self.LOSS_TERMS:
            info[key] = float(losses[key].detach())
        return info

    def state_dict(self) -> dict[str, Any]:
        return {
            "loss_module": self.loss_module.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "counters": {"frames_seen": self.frames_seen, "updates_done": self.updates_done},
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.loss_module.load_state_dict(state["loss_module"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.frames_seen = int(state["counters"]["frames_seen"])
        self.updates_done = int(state["counters"]["updates_done"])
