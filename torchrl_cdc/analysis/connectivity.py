"""What a communication graph looks like: the edge strengths ``S`` (Eq. 2) and the weights ``H``.

``s_uv = sigmoid(phi_s(c_uv))`` saturates: an edge below 0.01 is "dead" and one above 0.99
"always on", and neither passes a gradient to ``phi_s``. The message weights ``H`` (Eqs. 3-5)
decide what ``m_u = sum_v H_uv c_uv`` (Eq. 6) mixes: how much an agent keeps of its own message
(``H_uu``), how unevenly it reads the others, and whether ``H`` follows ``S`` at all (a kernel
that ignores ``S`` is a fixed average whatever the edges say).
"""

from __future__ import annotations

import torch

from torchrl_cdc.analysis.proximity import correlation
from torchrl_cdc.analysis.rollout import CommunicationRollout
from torchrl_cdc.keys import AGENTS

DEAD_EDGE = 0.01
ALWAYS_ON_EDGE = 0.99


def weight_statistics(strength: torch.Tensor, heat: torch.Tensor) -> dict[str, float]:
    """Of graphs ``strength`` ``S`` and weights ``heat`` ``H`` (G, N, N): the self-weight
    ``H_uu`` (mean, std), the off-diagonal ``H_uv`` (mean, the std within a graph averaged,
    max), their Pearson correlation with ``S_uv`` within a graph (averaged), and the share of
    the total weight on the others."""
    n = strength.shape[-1]
    off = ~torch.eye(n, dtype=torch.bool, device=strength.device)
    h_off = heat[:, off].reshape(heat.shape[0], -1)
    s_off = strength[:, off].reshape(strength.shape[0], -1)
    diagonal = heat.diagonal(dim1=-2, dim2=-1)
    return {
        "self_weight_mean": float(diagonal.mean()),
        "self_weight_std": float(diagonal.std()),
        "off_diagonal_mean": float(h_off.mean()),
        "off_diagonal_std_within_graph": float(h_off.std(-1).mean()),
        "off_diagonal_max": float(h_off.max()),
        "corr_H_with_S": float(correlation(h_off, s_off).mean()),
        "weight_on_others": float((h_off.sum(-1) / heat.sum((-1, -2))).mean()),
    }


def connectivity_statistics(rollout: CommunicationRollout) -> dict[str, float]:
    """Over the steps of a rollout before each episode's end: how many steps; the
    off-diagonal edge strengths ``s_uv`` (mean, std, the share dead below ``DEAD_EDGE`` and
    always on above ``ALWAYS_ON_EDGE``); and :func:`weight_statistics` of the step graphs."""
    if rollout.heat_kernel is None:
        raise ValueError("this rollout was recorded without the communication graph")
    within = rollout.steps_within()
    strength = rollout.rollout.get(AGENTS.connectivity)[within].double()  # (steps, N, N)
    heat = rollout.heat_kernel[within].double()
    off = ~torch.eye(rollout.n_agents, dtype=torch.bool, device=strength.device)
    s_off = strength[:, off]
    return {
        "steps": strength.shape[0],
        "strength_mean": float(s_off.mean()),
        "strength_std": float(s_off.std()),
        f"strength_below_{DEAD_EDGE}": float((s_off < DEAD_EDGE).double().mean()),
        f"strength_above_{ALWAYS_ON_EDGE}": float((s_off > ALWAYS_ON_EDGE).double().mean()),
        **weight_statistics(strength, heat),
    }
