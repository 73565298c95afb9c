"""The paper's evaluation metrics (Pesce & Montana, Section 4.1) and :func:`evaluate`.

Per task, over complete episodes (each reported as mean and population std over episodes):

* navigation: ``reward`` (episode return), ``collisions`` (colliding agent pairs summed over the
  episode's steps), ``distance`` (mean over landmarks of the closest agent's distance at the
  final step), ``occupied_landmarks`` (landmarks whose closest agent is within 0.1 at the final
  step) and ``success`` (all of them occupied at the final step);
* formation and line: ``reward``, ``time`` (the first step, counted from 1, at which every
  matched distance is below 0.05, or the horizon if that never happens) and ``success``
  (whether it happens during the episode);
* pack: ``reward``, ``distance`` (the farthest agent's distance to the landmark at the final
  step) and ``targets_caught`` (catches during the episode).

``reward`` is the episode return averaged over agents (all agents share the team reward on the
VMAS tasks). The metrics are read from the per-step ``("agents", "info", ...)`` entries of the
scenarios; on the PettingZoo ``simple_spread_v3`` env they are computed from the observations.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_cdc.envs.base import check_positive_int
from torchrl_cdc.envs.make_env import episode_horizon, scenario_name
from torchrl_cdc.envs.navigation import landmark_coverage
from torchrl_cdc.envs.pettingzoo import pettingzoo_info
from torchrl_cdc.keys import AGENTS

METRICS: dict[str, tuple[str, ...]] = {
    "navigation": ("reward", "collisions", "distance", "occupied_landmarks", "success"),
    "formation": ("reward", "time", "success"),
    "line": ("reward", "time", "success"),
    "pack": ("reward", "distance", "targets_caught"),
}
PRIMARY_METRIC: dict[str, str] = {
    "navigation": "reward",
    "formation": "success",
    "line": "success",
    "pack": "targets_caught",
}


def evaluate(
    policy: Callable[[TensorDictBase], TensorDictBase], env: EnvBase, episodes: int
) -> dict[str, dict[str, float]]:
    """Run ``episodes`` complete episodes of ``policy`` and return the task's metrics.

    The env's ``batch_size[0]`` environments run in parallel, for as many rounds as needed; each
    round resets the env and rolls out one fixed horizon (``break_when_any_done=False``; with
    ``terminate_on_success`` only each environment's first episode counts). The policy runs
    under ``torch.no_grad()`` and deterministic exploration.

    Returns:
        ``{metric: {"mean": ..., "std": ...}}`` with the keys of :data:`METRICS` for the task.
    """
    check_positive_int("episodes", episodes)
    task = scenario_name(env)
    horizon = episode_horizon(env)
    batch = env.batch_size[0] if len(env.batch_size) else 1
    per_round: list[dict[str, torch.Tensor]] = []
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(math.ceil(episodes / batch)):
            rollout = env.rollout(
                max_steps=horizon, policy=policy, auto_reset=True, break_when_any_done=False
            )
            per_round.append(episode_metrics(task, rollout.reshape(batch, horizon), env))
    return {
        key: mean_std(torch.cat([values[key] for values in per_round])[:episodes])
        for key in METRICS[task]
    }


def episode_metrics(task: str, rollout: TensorDictBase, env: EnvBase) -> dict[str, torch.Tensor]:
    """Per-episode metrics ``{name: [B]}`` from a ``[B, T]`` rollout that starts at a reset."""
    done = rollout.get(("next", "done")).reshape(rollout.shape).bool()
    # Steps after an environment's first done belong to later episodes.
    in_first = (done.long().cumsum(1) - done.long()) == 0
    horizon = rollout.shape[1]
    last = torch.where(done.any(1), done.long().argmax(1), horizon - 1)
    reward = rollout.get(("next", *AGENTS.reward)).mean(dim=(-2, -1))
    metrics = {"reward": (reward * in_first).sum(1)}
    info = _step_info(task, rollout, env)

    def at_last(values: torch.Tensor) -> torch.Tensor:
        return values.gather(1, last.unsqueeze(1)).squeeze(1)

    if task == "navigation":
        metrics["collisions"] = (info["collisions"] * in_first).sum(1)
        metrics["distance"] = at_last(info["distance"])
        metrics["occupied_landmarks"] = at_last(info["occupied_landmarks"])
        metrics["success"] = at_last(info["success"])
    elif task in ("formation", "line"):
        success = (info["success"] > 0) & in_first
        reached = success.any(1)
        first = success.long().argmax(1) + 1
        metrics["time"] = torch.where(reached, first, torch.full_like(first, horizon)).float()
        metrics["success"] = reached.float()
    elif task == "pack":
        metrics["distance"] = at_last(info["max_distance"])
        metrics["targets_caught"] = (info["caught"] * in_first).sum(1)
    else:
        raise ValueError(f"unknown task {task!r}")
    return {key: value.float() for key, value in metrics.items()}


def _step_info(task: str, rollout: TensorDictBase, env: EnvBase) -> dict[str, torch.Tensor]:
    """``{name: [B, T]}`` per-step team quantities."""
    info_key = ("next", *AGENTS("info"))
    if info_key in rollout.keys(include_nested=True):
        # Team entries are equal across agents: read agent 0.
        return {
            key: value[:, :, 0].reshape(rollout.shape)
            for key, value in rollout.get(info_key).items()
        }
    details = pettingzoo_info(env)
    if details is None or task != "navigation":
        raise ValueError("rollout has no ('agents', 'info') entries to compute metrics from")
    return navigation_info_from_observation(
        rollout.get(("next", *AGENTS.observation)), details.n_agents, details.agent_radius
    )


def navigation_info_from_observation(
    observation: torch.Tensor, n_agents: int, agent_radius: float
) -> dict[str, torch.Tensor]:
    """Navigation's per-step info from MPE observations ``[..., N, obs]``.

    MPE's observation starts ``[vel (2), pos (2), landmark_k - pos (2N), ...]``; agent 0's view
    places the landmarks, and every agent's own position gives the distances and collisions.
    """
    positions = observation[..., 2:4]  # [..., N, 2]
    seen_by_first = observation[..., 0, 4 : 4 + 2 * n_agents].unflatten(-1, (n_agents, 2))
    landmarks = positions[..., :1, :] + seen_by_first  # [..., K, 2]
    return landmark_coverage(positions, landmarks, agent_radius)[1]


def mean_std(values: torch.Tensor) -> dict[str, float]:
    """``{"mean", "std"}`` of ``values``, the population std (every episode is counted)."""
    values = values.double()
    return {"mean": values.mean().item(), "std": values.std(correction=0).item()}
