"""Why a Formation or Line team misses success: the target shape, or the spacing on it.

Both tasks succeed when every agent is within 0.05 of its matched target (paper Section 4.1).
A team can miss that in two ways, which need different things from the policy:

* **off the shape**: agents are not on the curve the targets lie on (the circle of radius 0.5
  round the landmark; the segment ``L0``-``L1``). Each agent sees the landmarks, so its own
  observation is enough to fix this.
* **badly spaced on it**: agents are on the curve but bunched (two near one vertex, a gap
  elsewhere). Agents do not observe each other, so only the messages (Eqs. 1 and 6) tell an
  agent where the others are: this part of the shortfall measures the coordination the
  communication has learned.

:func:`shape_distance` is an agent's distance to the curve; :func:`shortfall` compares it with
the matched target distance that the reward and success use, at the end of greedy episodes.

A team that misses can also be one that never settles: :func:`settling` measures, over the last
steps of each episode, how far agents still move and how often the optimal assignment hands an
agent another target (a team that circulates through the targets keeps both high while its
matched distance stays flat).
"""

from __future__ import annotations

import torch
from torch import Tensor

from torchrl_cdc.analysis.rollout import CommunicationRollout
from torchrl_cdc.envs.formation import SUCCESS_DISTANCE, TARGET_RADIUS
from torchrl_cdc.keys import AGENTS

SHAPED_TASKS = ("formation", "line")
SETTLE_STEPS = 10  # the last steps of an episode over which settling is measured


def shape_distance(scenario: str, agents: Tensor, landmarks: Tensor) -> Tensor:
    """Each agent's distance (E, N) to the curve its task's targets lie on.

    ``agents`` is (E, N, 2), ``landmarks`` (E, L, 2) as in
    :meth:`CommunicationRollout.final_positions`.
    """
    if scenario == "formation":
        radius = torch.linalg.vector_norm(agents - landmarks[:, :1], dim=-1)
        return (radius - TARGET_RADIUS).abs()
    if scenario == "line":
        start, end = landmarks[:, :1], landmarks[:, 1:2]
        direction = end - start
        along = ((agents - start) * direction).sum(-1) / (direction * direction).sum(-1)
        nearest = start + along.clamp(0, 1).unsqueeze(-1) * direction
        return torch.linalg.vector_norm(agents - nearest, dim=-1)
    raise ValueError(f"shape_distance covers {SHAPED_TASKS}, not {scenario!r}")


def shortfall(rollout: CommunicationRollout) -> dict[str, float]:
    """Shape against spacing at the end of the episodes of ``rollout``.

    Returns, averaged over episodes and agents: ``matched_distance`` (to the matched target, as
    the reward), ``shape_distance`` (to the curve), ``spacing_share`` (the part of the matched
    distance the curve does not explain, ``1 - shape / matched``), ``agents_on_shape`` and
    ``agents_at_target`` (fractions of agents within the success distance of each), and
    ``success_at_end`` (every agent at its target on the last step; the paper's success counts
    an episode that reached it at any step, so it can be higher).
    """
    agents, landmarks = rollout.final_positions()
    on_curve = shape_distance(rollout.scenario, agents, landmarks)
    per_step = rollout.rollout[("next", *AGENTS("info", "matched_distance"))]
    matched = rollout.at_last_step(per_step)[..., 0]
    mean_matched = matched.mean().item()
    return {
        "matched_distance": mean_matched,
        "shape_distance": on_curve.mean().item(),
        "spacing_share": 1 - on_curve.mean().item() / mean_matched if mean_matched > 0 else 0.0,
        "agents_on_shape": (on_curve < SUCCESS_DISTANCE).float().mean().item(),
        "agents_at_target": (matched < SUCCESS_DISTANCE).float().mean().item(),
        "success_at_end": (matched < SUCCESS_DISTANCE).all(-1).float().mean().item(),
    }


def settling(rollout: CommunicationRollout, steps: int = SETTLE_STEPS) -> dict[str, float]:
    """Whether the team has come to rest over the last ``steps`` steps of each episode.

    Returns ``late_motion``, the mean distance an agent moves per step, and
    ``late_target_changes``, the share of those steps on which the optimal assignment gives
    some agent another target than on the step before (from the env's ``matched_target``).
    """
    lengths = rollout.lengths.long()
    time = torch.arange(rollout.positions.shape[1] - 1, device=lengths.device)
    # (E, T): the episode's last `steps` steps
    last = (time >= (lengths - steps).clamp(min=0).unsqueeze(1)) & rollout.steps_within()
    late_motion = rollout.step_motion()[last].mean().item()
    targets = rollout.rollout[("next", *AGENTS("info", "matched_target"))][..., 0]  # (E, T, N)
    changed = (targets.diff(dim=1) != 0).any(-1)  # (E, T - 1): step t + 1 against step t
    counted = last[:, 1:] & last[:, :-1]
    return {
        "late_motion": late_motion,
        "late_target_changes": changed[counted].float().mean().item(),
    }


__all__ = ["SETTLE_STEPS", "SHAPED_TASKS", "settling", "shape_distance", "shortfall"]
