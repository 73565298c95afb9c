"""``CDCLoss``: the DDPG-style objective of CDC (paper Section 3.4).

* value loss ``(Q(o, a) - y)^2`` with ``y = r + gamma (1 - terminated) Q'(o', mu'(o'))``: the target
  actor recomputes the whole communication graph on ``o'`` and the target critic scores it;
* actor loss ``-Q(o, mu(o))``: all agents' actions come from one joint forward of the actor, so
  the gradient reaches the graph builder (Eqs. 1-2) through the heat kernel (Eqs. 3-6).

It is TorchRL's :class:`~torchrl.objectives.DDPGLoss` with CDC's defaults: target networks for
both the actor and the critic, multi-agent keys under the ``"agents"`` group, group-level
``done``/``terminated`` broadcast from the root when the env (VMAS) only writes them there, and
scalar diagnostics, and optionally MADDPG's penalty on the actor's pre-activations
(``action_penalty * mean(x^2)`` added to the actor loss; Lowe et al.'s code uses 1e-3), which
keeps a ``tanh`` head out of its saturated tails. For discrete actions the actor's
straight-through Gumbel-softmax sample is what the critic differentiates, as in the paper.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, dispatch
from tensordict.utils import NestedKey, unravel_key
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import DDPGLoss

from torchrl_cdc.keys import AGENTS
from torchrl_cdc.objectives.flags import broadcast_root_flags

_ROOT_FLAGS = ("done", "terminated")


class CDCLoss(DDPGLoss):
    """DDPG loss for a CDC actor and a centralised critic.

    Args:
        actor_network: a :class:`~torchrl_cdc.modules.CDCActor` (or any actor writing the action).
        value_network: a critic writing ``state_action_value`` (e.g.
            :class:`~torchrl_cdc.modules.RecurrentCentralCritic`).
        delay_actor, delay_value: keep target copies (both ``True``, as in DDPG and the paper).
        loss_function: ``"l2"`` (paper), ``"smooth_l1"`` or ``"l1"``.
        action_penalty: weight of ``mean(x^2)`` over the actor's pre-activations ``x`` in the
            actor loss (0 disables it).
        use_prioritized_weights: ``"auto"`` (as in TorchRL) weighs both losses by the batch's
            ``priority_weight`` where a prioritised sampler wrote one; ``False`` ignores it.

    Use ``loss.make_value_estimator(ValueEstimators.TD0, gamma=0.95)`` (the default estimator is
    TD(0)) and ``SoftUpdate(loss, tau=0.01)`` for the target networks.
    """

    @dataclass
    class _AcceptedKeys(DDPGLoss._AcceptedKeys):
        """Keys of the loss; defaults follow the ``"agents"`` group of VMAS and PettingZoo.

        Attributes:
            state_action_value: the critic's output.
                Defaults to ``("agents", "state_action_value")``.
            reward: per-agent reward. Defaults to ``("agents", "reward")``.
            done, terminated: per-agent flags; when absent they are broadcast from ``"done"`` and
                ``"terminated"`` at the root. Default to ``("agents", "done")`` and
                ``("agents", "terminated")``.
            priority: where the TD error is written for prioritised replay.
                Defaults to ``"td_error"``.
            action_preactivation: the actor's pre-activation penalised by ``action_penalty``.
                Defaults to the actor's ``preactivation_key`` where it has one (CDCActor and
                PolicyHead: the logits of a discrete head), else
                ``("agents", "action_preactivation")``.
        """

        state_action_value: NestedKey = AGENTS.state_action_value
        reward: NestedKey = AGENTS.reward
        done: NestedKey = AGENTS.done
        terminated: NestedKey = AGENTS.terminated
        action_preactivation: NestedKey = AGENTS.action_preactivation

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    @property
    def out_keys(self) -> list[str]:
        keys = ["loss_actor", "loss_value", "q_mean", "target_value_mean", "td_error"]
        if self.tensor_keys.action_preactivation in self.actor_network.out_keys:
            keys.insert(3, "action_preactivation_sq")
        return keys

    def __init__(
        self,
        actor_network: TensorDictModule,
        value_network: TensorDictModule,
        *,
        delay_actor: bool = True,
        delay_value: bool = True,
        loss_function: str = "l2",
        reduction: str | None = None,
        action_penalty: float = 0.0,
        use_prioritized_weights: str | bool = "auto",
    ) -> None:
        if action_penalty < 0:
            raise ValueError(f"action_penalty must be >= 0, got {action_penalty}")
        self.action_penalty = float(action_penalty)
        super().__init__(
            actor_network,
            value_network,
            delay_actor=delay_actor,
            delay_value=delay_value,
            loss_function=loss_function,
            reduction=reduction,
            use_prioritized_weights=use_prioritized_weights,
        )
        # An actor that names its raw output (CDCActor, PolicyHead: the logits of a discrete
        # head) is penalised there; any other actor through set_keys(action_preactivation=...).
        preactivation_key = getattr(actor_network, "preactivation_key", None)
        if preactivation_key is not None:
            self.set_keys(action_preactivation=preactivation_key)

    def _set_in_keys(self) -> None:
        super()._set_in_keys()
        # The root flags stand in for the group's where the env writes only those (VMAS), so a
        # batch trimmed to ``in_keys`` keeps them.
        root_flags = {unravel_key(("next", flag)) for flag in _ROOT_FLAGS}
        self._in_keys = sorted({*self._in_keys, *root_flags}, key=str)

    def _broadcast_flags(self, tensordict: TensorDictBase) -> TensorDictBase:
        return broadcast_root_flags(
            tensordict,
            self.tensor_keys.reward,
            dict(zip((self.tensor_keys.done, self.tensor_keys.terminated), _ROOT_FLAGS)),
        )

    def loss_actor(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict]:
        # DDPGLoss.loss_actor, keeping the actor's output for the pre-activation penalty.
        actor_input = tensordict.select(
            *self.actor_in_keys, *self.value_exclusive_keys, strict=False
        ).detach()
        with self.actor_network_params.to_module(self.actor_network, preserve_module_state=False):
            actor_output = self.actor_network(actor_input)
        # A fresh copy rather than DDPGLoss's cached detached view of the critic: on CUDA an LSTM
        # repacks whatever weights are swapped into it (cuDNN's flatten_parameters), which would
        # leave the cached view frozen at the first update, or bump the version of the live
        # weights the value loss's graph saved.
        critic_params = self.value_network_params.detach().clone()
        with critic_params.to_module(self.value_network, preserve_module_state=False):
            actor_output = self.value_network(actor_output)
        loss = -actor_output.get(self.tensor_keys.state_action_value).squeeze(-1)
        weights = self._maybe_get_priority_weight(tensordict)
        loss = self._reduce_loss(loss, tensordict=tensordict, weights=weights)
        preactivation = actor_output.get(self.tensor_keys.action_preactivation, None)
        if preactivation is None:
            if self.action_penalty:
                raise KeyError(
                    "action_penalty needs the actor to write "
                    f"{self.tensor_keys.action_preactivation}; set_keys(action_preactivation=...) "
                    "names where it writes its raw output"
                )
            return loss, {}
        square = preactivation.pow(2).mean()
        if self.action_penalty:
            loss = loss + self.action_penalty * square
        return loss, {"action_preactivation_sq": square.detach()}

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        tensordict = self._broadcast_flags(tensordict)
        # The actor is differentiated through its exploratory form (Gumbel-softmax for discrete
        # actions); continuous heads are deterministic either way.
        with set_exploration_type(ExplorationType.RANDOM):
            loss_value, value_info = self.loss_value(tensordict)
            loss_actor, actor_info = self.loss_actor(tensordict)
        return TensorDict(
            {
                **actor_info,
                "loss_actor": loss_actor,
                "loss_value": loss_value,
                "q_mean": value_info["pred_value"].mean(),
                "target_value_mean": value_info["target_value"].mean(),
                "td_error": value_info["td_error"].mean(),
            },
            batch_size=[],
        )


__all__ = ["CDCLoss"]
