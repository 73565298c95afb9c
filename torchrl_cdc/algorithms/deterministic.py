"""Shared machinery of the DDPG-family recipes (CDC and MADDPG).

Given an actor, a critic and a DDPG-style loss, it builds the two Adam optimisers, the
``SoftUpdate`` of the target networks, the exploration module of the collector, the update step
with gradient clipping, and the checkpoint state.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase, TensorDictSequential
from torchrl.modules import AdditiveGaussianModule, OrnsteinUhlenbeckProcessModule
from torchrl.objectives import LossModule, SoftUpdate, ValueEstimators

from torchrl_cdc.algorithms.base import OffPolicyRecipe, OffPolicySchedule, ensure_finite
from torchrl_cdc.keys import AGENTS
from torchrl_cdc.objectives import CDCLoss

EXPLORATIONS = ("gaussian", "ou")


@dataclass
class DeterministicActorCriticConfig:
    """Optimisation and exploration settings (paper defaults, Section 4.2)."""

    lr_actor: float = 1e-4
    lr_critic: float = 1e-3
    gamma: float = 0.95
    tau: float = 0.01
    max_grad_norm: float = 1.0
    exploration: str = "gaussian"
    sigma_init: float = 0.3
    sigma_end: float = 0.3
    sigma_anneal_frames: int = 1_000_000
    # Lowe et al.'s MADDPG code penalises the actor's squared pre-activations by 1e-3; without
    # it the tanh head saturates on Formation (most greedy pre-activations far out in its tails)
    # and the actor's gradient vanishes.
    action_penalty: float = 1e-3
    schedule: OffPolicySchedule = field(default_factory=OffPolicySchedule)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def unused_settings(self) -> dict[str, str]:
        """The settings these others leave without effect, each with why: a flag that sets one
        would be recorded in the run's config without having applied."""
        if self.sigma_end == self.sigma_init:
            return {"sigma_anneal_frames": "sigma_end equals sigma_init, so nothing anneals"}
        return {}

    def validate(self) -> None:
        self.schedule.validate()
        if self.exploration not in EXPLORATIONS:
            raise ValueError(f"exploration must be one of {EXPLORATIONS}, got {self.exploration!r}")
        if not 0.0 < self.tau <= 1.0 or not 0.0 <= self.gamma <= 1.0:
            raise ValueError("tau must be in (0, 1] and gamma in [0, 1]")
        if self.lr_actor <= 0 or self.lr_critic <= 0:
            raise ValueError("learning rates must be positive")
        if self.sigma_end > self.sigma_init or self.sigma_end < 0:
            raise ValueError("need 0 <= sigma_end <= sigma_init")
        if isinstance(self.sigma_anneal_frames, bool) or self.sigma_anneal_frames < 1:
            raise ValueError(
                f"sigma_anneal_frames must be a positive integer, got {self.sigma_anneal_frames!r}"
            )
        if self.action_penalty < 0:
            raise ValueError(f"action_penalty must be >= 0, got {self.action_penalty}")
        if not self.max_grad_norm > 0:
            raise ValueError(
                f"max_grad_norm must be positive (inf turns clipping off), got {self.max_grad_norm}"
            )


def make_ddpg_loss(
    actor: TensorDictModuleBase,
    critic: TensorDictModuleBase,
    config: DeterministicActorCriticConfig,
) -> CDCLoss:
    """The DDPG loss of the recipes: group keys, target actor and critic, the actor penalty."""
    return CDCLoss(actor, critic, action_penalty=config.action_penalty)


OU_THETA = 0.15
_NOISE_FIELDS = ("exploration", "sigma_init", "sigma_end", "sigma_anneal_frames")


def _refuse_noise_settings(config: DeterministicActorCriticConfig) -> None:
    """Discrete heads explore by sampling Gumbel-softmax actions: a noise setting would be
    recorded in the run's config without having applied."""
    defaults = DeterministicActorCriticConfig()
    changed = [name for name in _NOISE_FIELDS if getattr(config, name) != getattr(defaults, name)]
    if changed:
        raise ValueError(
            f"{', '.join(changed)} set the continuous actions' noise; discrete actions explore "
            "by sampling their Gumbel-softmax head, so these have no effect: drop them"
        )


class DeterministicActorCriticRecipe(OffPolicyRecipe):
    """An off-policy recipe around ``loss_module`` (a ``DDPGLoss`` or subclass)."""

    def __init__(
        self,
        actor: TensorDictModuleBase,
        loss_module: LossModule,
        action_spec,
        is_discrete: bool,
        config: DeterministicActorCriticConfig,
        device: torch.device | str = "cpu",
    ) -> None:
        super().__init__(config.schedule, device)
        if is_discrete:
            _refuse_noise_settings(config)
        self.config = config
        self.actor = actor
        self.policy = actor
        self.loss_module = loss_module
        self.loss_module.make_value_estimator(ValueEstimators.TD0, gamma=config.gamma)
        self.target_updater = SoftUpdate(self.loss_module, tau=config.tau)
        self.actor_optimizer = torch.optim.Adam(
            self.loss_module.actor_network_params.flatten_keys().values(), lr=config.lr_actor
        )
        self.critic_optimizer = torch.optim.Adam(
            self.loss_module.value_network_params.flatten_keys().values(), lr=config.lr_critic
        )
        self.exploration_module = None if is_discrete else self._make_exploration(action_spec)
        if self.exploration_module is None:
            # Discrete heads sample Gumbel-softmax actions when exploring.
            self.collector_policy = actor
        else:
            self.collector_policy = TensorDictSequential(actor, self.exploration_module)

    def _make_exploration(self, action_spec):
        # The per-agent spec (N, action) without env batch dims, so the same module serves
        # collectors whose envs have another batch size (e.g. MultiSyncCollector workers).
        while action_spec.ndim > 2:
            action_spec = action_spec[0]
        common = {"spec": action_spec.to(self.device), "action_key": AGENTS.action}
        steps = max(self.config.sigma_anneal_frames, 1)
        if self.config.exploration == "gaussian":
            return AdditiveGaussianModule(
                sigma_init=float(self.config.sigma_init),
                sigma_end=float(self.config.sigma_end),
                annealing_num_steps=steps,
                **common,
            ).to(self.device)
        # One step of the process per env step (DDPG's OU: theta 0.15), scaled so that sigma is
        # its stationary standard deviation, as for the Gaussian; it starts from 0 each episode.
        # The anneal scales the whole process (TorchRL's eps), linearly to sigma_end.
        theta, sigma = OU_THETA, float(self.config.sigma_init)
        return OrnsteinUhlenbeckProcessModule(
            eps_init=1.0,
            eps_end=self.config.sigma_end / sigma if sigma else 1.0,
            annealing_num_steps=steps,
            theta=theta,
            dt=1.0,
            sigma=sigma * math.sqrt(2 * theta - theta**2),
            is_init_key="is_init",
            **common,
        ).to(self.device)

    def after_collection(self, frames: int) -> None:
        if self.exploration_module is not None and self.config.sigma_end < self.config.sigma_init:
            self.exploration_module.step(frames)

    def update(self, batch: TensorDictBase) -> dict[str, torch.Tensor]:
        losses = self.loss_module(batch)
        self.actor_optimizer.zero_grad(set_to_none=True)
        self.critic_optimizer.zero_grad(set_to_none=True)
        # The actor loss sees detached critic parameters and the value loss sees stored actions,
        # so one backward pass gives both gradients.
        (losses["loss_actor"] + losses["loss_value"]).backward()
        optimizers = {"critic": self.critic_optimizer, "actor": self.actor_optimizer}
        info: dict[str, torch.Tensor] = {}
        for name, optimizer in optimizers.items():
            params = [p for group in optimizer.param_groups for p in group["params"]]
            norm = torch.nn.utils.clip_grad_norm_(params, self.config.max_grad_norm)
            # Before clipping, so the log shows how often and by how much clipping bites.
            info[f"grad_norm_{name}"] = norm.detach()
        # Checked before any step, so a NaN never reaches the parameters or the targets.
        ensure_finite(
            {"loss_actor": losses["loss_actor"], "loss_value": losses["loss_value"], **info}
        )
        for optimizer in optimizers.values():
            optimizer.step()
        self.target_updater.step()
        info.update(
            (key, value.detach().float().mean())
            for key, value in losses.items()
            if key.startswith("loss") or value.numel() == 1
        )
        return info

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
