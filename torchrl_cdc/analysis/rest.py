"""Does a trained Formation or Line team stay once it has reached the optimal configuration?

:func:`~torchrl_cdc.analysis.shortfall.settling` finds Line's trained teams still moving at the
end of their episodes. This probe starts every episode *at* the optimum, each agent on its
matched target with zero velocity, and asks three questions of a trained run:

* does the greedy actor rest there? (``actor_push``: mean distance of its action from the rest
  action, the zero force; for one-hot actions VMAS's action 0, which is no force);
* does the critic value resting above the actor's own action? (``critic_prefers_rest``: the
  share of episodes with ``Q(o*, rest) > Q(o*, pi(o*))``; ``critic_slope_at_rest``: the norm
  of one agent's ``dQ/da`` at rest, the push the actor's gradient gets there);
* where does the team go from there? (mean matched distance and success after each of
  :data:`DRIFT_STEPS` steps of the greedy policy, and ``speed_at_end``, the agents' mean
  speed on the episode's last step).

Formation's targets turn with the team, so a team that keeps circling loses nothing there;
Line's are fixed, so a team that does not rest drifts off them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from torch import Tensor
from torchrl.data import OneHot
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_cdc.analysis.shortfall import SHAPED_TASKS
from torchrl_cdc.envs import episode_horizon, scenario_of
from torchrl_cdc.keys import AGENTS
from torchrl_cdc.training.run_loader import load_run, make_run_env

__all__ = ["DRIFT_STEPS", "place_on_targets", "rest_action", "rest_probe", "value_and_action_slope"]

DRIFT_STEPS = (1, 5, 10, 25)  # and the episode's last step


def rest_action(env: EnvBase) -> Tensor:
    """The action that applies no force, for every agent of every environment."""
    spec = env.full_action_spec[AGENTS.action]
    action = torch.zeros(spec.shape, device=spec.device)
    if isinstance(spec, OneHot):
        action[..., 0] = 1.0  # VMAS maps the first discrete action to no force
    return action


def place_on_targets(env: EnvBase) -> TensorDictBase:
    """Reset ``env`` with each agent on its matched target at rest; the observation there.

    The placement takes the env's first step (a rest step, which moves nobody), so the returned
    tensordict holds the observations of the optimal configuration.
    """
    scenario = scenario_of(env)
    if scenario.name not in SHAPED_TASKS:
        raise ValueError(f"the rest probe needs one of {SHAPED_TASKS}, got {scenario.name!r}")
    tensordict = env.reset()
    targets = scenario.compute_step_state()["targets"]
    for index, agent in enumerate(scenario.world.agents):
        agent.set_pos(targets[:, index].clone(), batch_index=None)
        agent.set_vel(torch.zeros_like(targets[:, index]), batch_index=None)
    tensordict.set(AGENTS.action, rest_action(env))
    return env.step(tensordict)["next"]


def _state_action_value(recipe: Any, observation: TensorDictBase, action: Tensor) -> Tensor:
    loss = recipe.loss_module
    tensordict = observation.clone()
    tensordict.set(AGENTS.action, action)
    with loss.value_network_params.to_module(loss.value_network):
        return loss.value_network(tensordict).get(loss.tensor_keys.state_action_value)


def value_and_action_slope(
    recipe: Any, observation: TensorDictBase, action: Tensor
) -> tuple[Tensor, Tensor]:
    """The critic's team value ``Q (..., N, 1)`` at ``action`` and each agent's ``|dQ/da_j|``
    ``(..., N)``, from one pass."""
    probe_action = action.clone().requires_grad_(True)
    value = _state_action_value(recipe, observation, probe_action)
    # The team value is broadcast to every agent: one copy of it, or the slope would be N times
    # dQ/da_j.
    (slope,) = torch.autograd.grad(value[..., 0, :].sum(), probe_action)
    return value.detach(), slope.norm(dim=-1)


def rest_probe(
    run_dir: str | Path, episodes: int = 200, *, seed: int = 777, checkpoint: str = "best.pt"
) -> dict[str, Any]:
    """The three answers above for one run, over ``episodes`` optimal starts."""
    env = make_run_env(run_dir, episodes, seed=seed)
    loaded = load_run(run_dir, env, checkpoint=checkpoint, with_recipe=True)
    if not hasattr(loaded.recipe.loss_module, "value_network"):
        raise ValueError(f"a {loaded.algorithm} run has no state-action critic")
    observation = place_on_targets(env)
    rest = rest_action(env)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        actor = loaded.policy(observation.clone())[AGENTS.action]
        q_actor = _state_action_value(loaded.recipe, observation, actor).reshape(episodes, -1)
    q_rest, slope = value_and_action_slope(loaded.recipe, observation, rest)
    q_rest = q_rest.reshape(episodes, -1)

    horizon = episode_horizon(env)
    report_after = {*DRIFT_STEPS, horizon - 1}
    drift = {}
    tensordict = observation
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        for step in range(1, horizon):
            tensordict = env.step(loaded.policy(tensordict))["next"]
            if step in report_after:
                state = scenario_of(env).compute_step_state()
                drift[step] = {
                    "matched_distance": state["info"]["matched_distance"].mean().item(),
                    "success": state["success"].float().mean().item(),
                }
    return {
        "scenario": scenario_of(env).name,
        "frames": loaded.checkpoint_frames,
        "actor_push": (actor - rest).norm(dim=-1).mean().item(),
        "critic_prefers_rest": (q_rest > q_actor).float().mean().item(),
        "q_actor": q_actor.mean().item(),
        "q_rest": q_rest.mean().item(),
        "critic_slope_at_rest": slope.mean().item(),
        "drift": drift,
        "speed_at_end": scenario_of(env).agent_velocities().norm(dim=-1).mean().item(),
    }
