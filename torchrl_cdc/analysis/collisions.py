"""When a Navigation team collides: its collisions per stretch of the episode.

Navigation's reward charges 1 per colliding pair per step (:mod:`torchrl_cdc.envs.navigation`),
so reward plus collisions is the landmark coverage alone, and the collisions are the rest.
Counting them by stretch of the episode tells agents that collide in transit, from the first
steps, from agents that crowd at the landmarks at the end; how far the agents move in each
stretch tells a team that settles on its landmarks from one that keeps moving. The pairs are
counted with the task's own rule (:func:`~torchrl_cdc.envs.navigation.landmark_coverage`), so
the total is the ``collisions`` metric of the same episodes.
"""

from __future__ import annotations

import torch

from torchrl_cdc.analysis.rollout import CommunicationRollout
from torchrl_cdc.envs.navigation import NavigationScenario, landmark_coverage

STRETCHES = 3  # first, middle and last third of the episode


def collision_timing(rollout: CommunicationRollout, stretches: int = STRETCHES) -> dict:
    """Mean colliding pairs per episode of a Navigation ``rollout``, in all and per stretch,
    and its landmark coverage.

    Returns ``{"collisions": float, "coverage": float, "path_length": float, "stretches":
    [{"steps": "1-8", "collisions": float, "motion": float}, ...]}``: ``coverage`` is the
    reward's other term, minus the summed distance from each landmark to its closest agent, per
    episode; ``path_length`` the distance an agent travels in an episode, ``motion`` the mean
    distance an agent moves in one step of the stretch. The stretches split the horizon into
    ``stretches`` near-equal runs of steps (steps after an episode's end count nothing).
    """
    if rollout.scenario != NavigationScenario.name:
        raise ValueError(f"a {rollout.scenario} run; collision timing covers navigation")
    if stretches < 1:
        raise ValueError(f"stretches must be at least 1, got {stretches}")
    # Index t + 1 of the positions is where step t left the agents, which is what the env's
    # reward and collision count of step t see.
    closest, info = landmark_coverage(
        rollout.positions[:, 1:], rollout.landmarks[:, 1:], NavigationScenario.agent_radius
    )
    horizon = info["collisions"].shape[1]
    within = rollout.steps_within()
    per_step = info["collisions"] * within
    moved = rollout.step_motion().mean(-1) * within
    episodes_at_step = within.sum(0)  # how many episodes each step counts
    bounds = torch.linspace(0, horizon, stretches + 1).round().long().tolist()
    return {
        "collisions": float(per_step.sum(1).mean()),
        "coverage": float(-(closest.sum(-1) * within).sum(1).mean()),
        "path_length": float(moved.sum(1).mean()),
        "stretches": [
            {
                "steps": f"{start + 1}-{end}",
                "collisions": float(per_step[:, start:end].sum(1).mean()),
                "motion": float(
                    moved[:, start:end].sum() / episodes_at_step[start:end].sum().clamp_min(1)
                ),
            }
            for start, end in zip(bounds[:-1], bounds[1:])
        ],
    }
