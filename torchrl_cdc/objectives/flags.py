"""Group-level ``done``/``terminated`` for multi-agent losses.

VMAS writes these flags once per env (root ``"done"``, shape ``(..., 1)``), while TorchRL's losses
and value estimators read them next to the per-agent reward (``(..., N, 1)``), as in TorchRL's
multi-agent examples. This copies the root flags of ``"next"`` into the group when absent.
"""

from __future__ import annotations

from tensordict import TensorDictBase
from tensordict.utils import NestedKey, unravel_key


def broadcast_root_flags(
    tensordict: TensorDictBase,
    reward_key: NestedKey,
    flag_keys: dict[NestedKey, str],
) -> TensorDictBase:
    """Set ``("next", group_key)`` from ``("next", root_key)`` expanded to the reward's shape.

    Args:
        tensordict: a batch with a ``"next"`` sub-tensordict.
        reward_key: the per-agent reward key (inside ``"next"``), whose shape the flags take.
        flag_keys: group-level flag key -> root flag name, e.g.
            ``{("agents", "done"): "done", ("agents", "terminated"): "terminated"}``.
    """
    reward_shape = tensordict.get(unravel_key(("next", reward_key))).shape
    for group_key, root_key in flag_keys.items():
        next_key = unravel_key(("next", group_key))
        if next_key in tensordict.keys(include_nested=True):
            continue
        root_flag = tensordict.get(("next", root_key))
        while root_flag.ndim < len(reward_shape):
            root_flag = root_flag.unsqueeze(-2)
        tensordict.set(next_key, root_flag.expand(reward_shape))
    return tensordict
