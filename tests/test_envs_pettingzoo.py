"""The PettingZoo path (mpe2's simple_spread_v3) and cross-checks against mpe2's task code.

Skipped when mpe2 is not installed (it is an optional dependency).
"""

import numpy as np
import pytest
import torch
from torchrl.envs.utils import check_env_specs

from torchrl_cdc.envs import (
    METRICS,
    episode_horizon,
    evaluate,
    make_env,
    make_pettingzoo_env,
    oracle_policy,
    scenario_name,
    scenario_of,
)

pytest.importorskip("mpe2")
from mpe2 import simple_formation_v1, simple_line_v1, simple_spread_v3  # noqa: E402


@pytest.mark.parametrize("continuous", [True, False])
def test_pettingzoo_env_has_the_vmas_layout(continuous: bool) -> None:
    n, n_envs = 3, 2
    env = make_env("simple_spread_v3", n, n_envs, seed=0, continuous_actions=continuous)
    check_env_specs(env, seed=0)
    assert scenario_name(env) == "navigation" and episode_horizon(env) == 25
    td = env.reset()
    assert td["agents", "observation"].shape == (n_envs, n, 6 * n)
    assert td["done"].shape == (n_envs, 1)
    assert env.full_action_spec["agents", "action"].shape == (n_envs, n, 5)  # 5-D or one-hot
    rollout = env.rollout(30, break_when_any_done=False)
    assert rollout["next", "agents", "reward"].shape == (n_envs, 30, n, 1)
    assert ("next", "agents", "episode_reward") in rollout.keys(include_nested=True)
    done = rollout["next", "done"][..., 0]
    assert done[:, 24].all() and not done[:, :24].any()


@pytest.mark.parametrize("continuous", [True, False])
def test_pettingzoo_evaluate_with_oracle_and_random(continuous: bool) -> None:
    env = make_pettingzoo_env(
        "simple_spread_v3", 3, seed=1, num_envs=8, continuous_actions=continuous
    )
    oracle = evaluate(oracle_policy(env), env, 8)
    random = evaluate(env.rand_action, env, 8)
    assert tuple(oracle) == METRICS["navigation"]
    assert oracle["occupied_landmarks"]["mean"] >= 2.5 > random["occupied_landmarks"]["mean"]
    assert oracle["reward"]["mean"] > random["reward"]["mean"]


def test_pettingzoo_seeding_and_arguments() -> None:
    def first_obs(seed: int) -> torch.Tensor:
        return make_pettingzoo_env("simple_spread_v3", 3, seed=seed, num_envs=2).reset()[
            "agents", "observation"
        ]

    assert torch.equal(first_obs(5), first_obs(5))
    assert not torch.equal(first_obs(5), first_obs(6))
    with pytest.raises(ValueError, match="unknown simple_spread_v3 kwargs"):
        make_pettingzoo_env("simple_spread_v3", 3, seed=0, collisions=True)
    with pytest.raises(ValueError, match="n_agents"):
        make_pettingzoo_env("simple_spread_v3", 1, seed=0)
    with pytest.raises(ValueError, match="unknown PettingZoo task"):
        make_pettingzoo_env("simple_tag_v3", 3, seed=0)
    for bad_ratio in (2.0, -0.1, "0.5", True, float("nan")):
        with pytest.raises(ValueError, match="local_ratio must be a number in"):
            make_pettingzoo_env("simple_spread_v3", 3, seed=0, local_ratio=bad_ratio)
    with pytest.raises(ValueError, match="terminate_on_success must be a bool"):
        make_pettingzoo_env("simple_spread_v3", 3, seed=0, terminate_on_success="false")
    shared = make_pettingzoo_env("simple_spread_v3", 3, seed=0, local_ratio=0, num_envs=1)
    assert shared.reset()["agents", "observation"].shape == (1, 3, 18)


def copy_state_into_mpe2(scenario, world, b: int) -> None:
    positions = scenario.agent_positions()[b].double().numpy()
    velocities = scenario.agent_velocities()[b].double().numpy()
    for i, agent in enumerate(world.agents):
        agent.state.p_pos, agent.state.p_vel = positions[i].copy(), velocities[i].copy()
    landmarks = scenario.landmark_pos[b].double().numpy().reshape(-1, 2)
    for k, landmark in enumerate(world.landmarks):
        landmark.state.p_pos = landmarks[k].copy()


@pytest.mark.parametrize(
    ("name", "module"),
    [
        ("navigation", simple_spread_v3),
        ("formation", simple_formation_v1),
        ("line", simple_line_v1),
    ],
)
def test_rewards_and_observations_match_mpe2(name: str, module) -> None:
    # Same state in both implementations: the same observation and the same team reward.
    n, n_envs = 5, 4
    env = make_env(name, n, n_envs, seed=7)
    scenario = scenario_of(env)
    reference = module.parallel_env(N=n).unwrapped
    reference.reset(seed=0)
    mpe_scenario, world = reference.scenario, reference.world
    rollout = env.rollout(12)
    td = env.reset()
    for step in range(12):
        out = env.step(td.update({("agents", "action"): rollout["agents", "action"][:, step]}))
        td = env.step_mdp(out)
        for b in range(n_envs):
            copy_state_into_mpe2(scenario, world, b)
            if name == "line":
                mpe_scenario._expected_positions = list(scenario.target_pos[b].double().numpy())
            expected_obs = np.stack(
                [mpe_scenario.observation(agent, world) for agent in world.agents]
            )
            ours = out["next", "agents", "observation"][b].double().numpy()
            np.testing.assert_allclose(ours, expected_obs[:, : ours.shape[1]], atol=1e-5)
            expected_reward = mpe_scenario.global_reward(world)
            if name == "navigation":
                # mpe2's local term is -1 per collision of each agent: each pair counted twice.
                collisions = sum(mpe_scenario.reward(agent, world) for agent in world.agents)
                expected_reward += collisions / 2
            reward = out["next", "agents", "reward"][b, 0, 0].item()
            assert reward == pytest.approx(expected_reward, abs=1e-4)


def test_the_drawings_refuse_a_pettingzoo_task_up_front() -> None:
    from torchrl_cdc.envs import check_vmas_task

    check_vmas_task("formation", "the drawings")
    with pytest.raises(ValueError, match="the drawings need a VMAS task .* not simple_spread_v3"):
        check_vmas_task("simple_spread_v3", "the drawings")
