"""The agent group's TensorDict keys, defined once.

VMAS and TorchRL's PettingZoo wrapper put every per-agent entry under one group,
``"agents"`` here: ``(group, "observation")``, ``(group, "action")``, ``("next", group,
"reward")``, and so on. Every module, loss, recipe and analysis takes its default keys from
:data:`AGENTS`; a policy for another group name uses ``GroupKeys("name")``.
"""

from __future__ import annotations

from dataclasses import dataclass

GROUP = "agents"


@dataclass(frozen=True)
class GroupKeys:
    """The nested keys of one agent group (``GroupKeys("agents").observation`` and so on)."""

    group: str = GROUP

    def __call__(self, *names: str) -> tuple[str, ...]:
        """Any other entry of the group, e.g. ``AGENTS("info", "success")``."""
        return (self.group, *names)

    @property
    def observation(self) -> tuple[str, str]:
        return (self.group, "observation")

    @property
    def action(self) -> tuple[str, str]:
        return (self.group, "action")

    @property
    def reward(self) -> tuple[str, str]:
        return (self.group, "reward")

    @property
    def done(self) -> tuple[str, str]:
        return (self.group, "done")

    @property
    def terminated(self) -> tuple[str, str]:
        return (self.group, "terminated")

    @property
    def episode_reward(self) -> tuple[str, str]:
        return (self.group, "episode_reward")

    @property
    def pairwise_message(self) -> tuple[str, str]:
        return (self.group, "pairwise_message")

    @property
    def connectivity(self) -> tuple[str, str]:
        return (self.group, "connectivity")

    @property
    def message(self) -> tuple[str, str]:
        return (self.group, "message")

    @property
    def heat_kernel(self) -> tuple[str, str]:
        return (self.group, "heat_kernel")

    @property
    def logits(self) -> tuple[str, str]:
        return (self.group, "logits")

    @property
    def action_preactivation(self) -> tuple[str, str]:
        return (self.group, "action_preactivation")

    @property
    def state_action_value(self) -> tuple[str, str]:
        return (self.group, "state_action_value")


AGENTS = GroupKeys()
