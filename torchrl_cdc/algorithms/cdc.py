"""The CDC recipe: actor, recurrent critic, ``CDCLoss``, exploration and the paper's schedule.

Defaults are the paper's (Section 4.2): two hidden layers of 64 units, an LSTM critic with 64
units, Adam with learning rates 1e-4 (actor) and 1e-3 (critic), gamma = 0.95, tau = 0.01, a
replay buffer of 1e6 transitions, batches of 1024 and one update per 100 new transitions, and
heat-kernel stable time threshold delta = 0.05.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictSequential
from torchrl.envs import EnvBase
from torchrl.modules import AdditiveGaussianModule, OrnsteinUhlenbeckProcessModule
from torchrl.objectives import SoftUpdate, ValueEstimators

from torchrl_cdc.algorithms.base import OffPolicyRecipe, OffPolicySchedule
from torchrl_cdc.modules import CDCActor, MLPCentralCritic, RecurrentCentralCritic
from torchrl_cdc.objectives import CDCLoss

WEIGHTINGS = ("heat", "heat_fixed", "softmax", "mean", "knn", "self")
CRITICS = ("lstm", "mlp")
EXPLORATIONS = ("gaussian", "ou")


@dataclass
class CDCConfig:
    """Hyperparameters of CDC; every field is a command-line flag of ``examples/train_cdc.py``."""

    message_dim: int = 64
    hidden_sizes: tuple[int, ...] = (64, 64)
    weighting: str = "heat"
    delta: float = 0.05
    fixed_time: float = 1.0
    critic: str = "lstm"
    critic_hidden: int = 64
    shuffle_agents: bool = False
    lr_actor: float = 1e-4
    lr_critic: float = 1e-3
    gamma: float = 0.95
    tau: float = 0.01
    max_grad_norm: float = 1.0
    exploration: str = "gaussian"
    sigma_init: float = 0.3
    sigma_end: float = 0.3
    sigma_anneal_frames: int = 1_000_000
    schedule: OffPolicySchedule = field(default_factory=OffPolicySchedule)

    def validate(self) -> None:
        if self.weighting not in WEIGHTINGS:
            raise ValueError(f"weighting must be one of {WEIGHTINGS}, got {self.weighting!r}")
        if self.critic not in CRITICS:
            raise ValueError(f"critic must be one of {CRITICS}, got {self.critic!r}")
        if self.exploration not in EXPLORATIONS:
            raise ValueError(f"exploration must be one of {EXPLORATIONS}, got {self.exploration!r}")
        if not 0.0 < self.delta < 1.0:
            raise ValueError(f"delta must be in (0, 1), got {self.delta}")
        if not 0.0 < self.tau <= 1.0 or not 0.0 <= self.gamma <= 1.0:
            raise ValueError("tau must be in (0, 1] and gamma in [0, 1]")
        if self.sigma_end > self.sigma_init:
            raise ValueError("sigma_end must not exceed sigma_init")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class CDCRecipe(OffPolicyRecipe):
    """CDC for the ``"agents"`` group of a VMAS or PettingZoo env."""

    name = "cdc"

    def __init__(self, env: EnvBase, config: CDCConfig, device: torch.device | str = "cpu") -> None:
        config.validate()
        super().__init__(config.schedule, device)
        self.config = config
        observation_dim = env.observation_spec["agents", "observation"].shape[-1]
        action_spec = env.full_action_spec["agents", "action"]
        n_agents = action_spec.shape[-2]
        action_dim = action_spec.shape[-1]
        attention_kwargs: dict[str, Any] = {}
        if config.weighting == "heat_fixed":
            attention_kwargs["p"] = config.fixed_time
        self.actor = CDCActor(
            observation_dim,
            action_spec,
            message_dim=config.message_dim,
            hidden_sizes=config.hidden_sizes,
            weighting=config.weighting,
            delta=config.delta,
            **attention_kwargs,
        ).to(self.device)
        if config.critic == "lstm":
            self.critic = RecurrentCentralCritic(
                observation_dim,
                action_dim,
                config.critic_hidden,
                shuffle_agents=config.shuffle_agents,
            )
        else:
            self.critic = MLPCentralCritic(
                observation_dim, action_dim, n_agents, config.hidden_sizes
            )
        self.critic = self.critic.to(self.device)
        self.policy = self.actor
        self.exploration_module = self._make_exploration(action_spec)
        if self.exploration_module is None:
            self.collector_policy = self.actor
        else:
            self.collector_policy = TensorDictSequential(self.actor, self.exploration_module)

        self.loss_module = CDCLoss(self.actor, self.critic)
        self.loss_module.make_value_estimator(ValueEstimators.TD0, gamma=config.gamma)
        self.target_updater = SoftUpdate(self.loss_module, tau=config.tau)
        self.actor_optimizer = torch.optim.Adam(
            self.loss_module.actor_network_params.flatten_keys().values(), lr=config.lr_actor
        )
        self.critic_optimizer = torch.optim.Adam(
            self.loss_module.value_network_params.flatten_keys().values(), lr=config.lr_critic
        )

    def _make_exploration(self, action_spec):
        if self.actor.is_discrete:
            return None  # the policy head samples Gumbel-softmax actions when exploring
        common = {"spec": action_spec.to(self.device), "action_key": ("agents", "action")}
        if self.config.exploration == "gaussian":
            return AdditiveGaussianModule(
                sigma_init=float(self.config.sigma_init),
                sigma_end=float(self.config.sigma_end),
                annealing_num_steps=max(self.config.sigma_anneal_frames, 1),
                **common,
            ).to(self.device)
        return OrnsteinUhlenbeckProcessModule(
            annealing_num_steps=max(self.config.sigma_anneal_frames, 1),
            sigma=float(self.config.sigma_init),
            sigma_min=float(self.config.sigma_end),
            is_init_key=("agents", "_ou_is_init"),
            **common,
        ).to(self.device)

    def after_collection(self, frames: int) -> None:
        if self.exploration_module is not None and self.config.sigma_end < self.config.sigma_init:
            self.exploration_module.step(frames)

    def update(self, batch: TensorDictBase) -> dict[str, float]:
        losses = self.loss_module(batch)
        self.actor_optimizer.zero_grad(set_to_none=True)
        self.critic_optimizer.zero_grad(set_to_none=True)
        # The actor loss sees detached critic parameters and the value loss sees stored actions,
        # so one backward pass gives both gradients.
        (losses["loss_actor"] + losses["loss_value"]).backward()
        for optimizer in (self.critic_optimizer, self.actor_optimizer):
            params = [p for group in optimizer.param_groups for p in group["params"]]
            torch.nn.utils.clip_grad_norm_(params, self.config.max_grad_norm)
            optimizer.step()
        self.target_updater.step()
        return {key: float(value) for key, value in losses.items()}

    def state_dict(self) -> dict[str, Any]:
        state: dict[str, Any] = {
            "loss_module": self.loss_module.state_dict(),
            "actor_optimizer": self.actor_optimizer.state_dict(),
            "critic_optimizer": self.critic_optimizer.state_dict(),
            "counters": self.counters(),
        }
        if self.exploration_module is not None:
            state["exploration"] = self.exploration_module.state_dict()
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.loss_module.load_state_dict(state["loss_module"])
        self.actor_optimizer.load_state_dict(state["actor_optimizer"])
        self.critic_optimizer.load_state_dict(state["critic_optimizer"])
        if self.exploration_module is not None and "exploration" in state:
            self.exploration_module.load_state_dict(state["exploration"])
        self.load_counters(state["counters"])
