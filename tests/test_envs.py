"""The VMAS task environments: specs, shapes, task definitions, seeding, arguments, metrics."""

import math

import numpy as np
import pytest
import torch
from scipy.optimize import linear_sum_assignment
from tensordict import TensorDict
from torchrl.data import OneHot
from torchrl.envs.utils import check_env_specs

from torchrl_cdc.envs import (
    METRICS,
    PRIMARY_METRIC,
    SCENARIOS,
    episode_horizon,
    evaluate,
    make_env,
    oracle_policy,
    scenario_name,
    scenario_of,
)

N_ENVS = 4
OBS_DIM = {"formation": 6, "line": 8, "pack": 7}


def obs_dim(name: str, n: int) -> int:
    return 4 * n + 2 if name == "navigation" else OBS_DIM[name]


def constant_action(env, value) -> TensorDict:
    """A tensordict asking every agent for ``value`` (a 2-D force or a discrete index)."""
    spec = env.full_action_spec["agents", "action"]
    if isinstance(value, int):
        value = torch.nn.functional.one_hot(torch.tensor(value), spec.shape[-1])
    action = torch.as_tensor(value, dtype=spec.dtype).expand(spec.shape).clone()
    return TensorDict({("agents", "action"): action}, batch_size=env.batch_size)


@pytest.mark.parametrize("continuous", [True, False])
@pytest.mark.parametrize("name", SCENARIOS)
def test_specs(name: str, continuous: bool) -> None:
    env = make_env(name, 4, N_ENVS, seed=0, continuous_actions=continuous)
    check_env_specs(env, seed=0)
    action = env.full_action_spec["agents", "action"]
    if continuous:
        assert action.shape == (N_ENVS, 4, 2)
        assert torch.all(action.space.low == -1) and torch.all(action.space.high == 1)
    else:
        assert isinstance(action, OneHot) and action.shape == (N_ENVS, 4, 5)


@pytest.mark.parametrize("name", SCENARIOS)
def test_keys_shapes_and_team_reward(name: str) -> None:
    n = 4
    env = make_env(name, n, N_ENVS, seed=0)
    assert scenario_name(env) == name
    assert [agent.name for agent in scenario_of(env).world.agents] == [
        f"agent_{i}" for i in range(n)
    ]
    td = env.reset()
    assert td["agents", "observation"].shape == (N_ENVS, n, obs_dim(name, n))
    assert td["done"].shape == td["terminated"].shape == (N_ENVS, 1)
    rollout = env.rollout(5, auto_reset=False, tensordict=td)
    reward = rollout["next", "agents", "reward"]
    assert reward.shape == (N_ENVS, 5, n, 1)
    assert torch.equal(reward, reward[:, :, :1].expand_as(reward)), "team reward differs by agent"
    episode_reward = rollout["next", "agents", "episode_reward"]
    torch.testing.assert_close(episode_reward[:, -1], reward.sum(1))
    for value in rollout["next", "agents", "info"].values():
        assert value.shape[:3] == (N_ENVS, 5, n)


@pytest.mark.parametrize("name", ["formation", "line", "pack"])
def test_observation_size_does_not_depend_on_team_size(name: str) -> None:
    for n in (3, 4, 10):
        env = make_env(name, n, 2, seed=0)
        assert env.observation_spec["agents", "observation"].shape[-1] == OBS_DIM[name]


@pytest.mark.parametrize("name", SCENARIOS)
def test_fixed_horizon(name: str) -> None:
    env = make_env(name, 3, 2, seed=0)
    horizon = 25 if name == "navigation" else 50
    assert episode_horizon(env) == horizon
    rollout = env.rollout(horizon + 3, break_when_any_done=False)
    done = rollout["next", "done"][..., 0]
    assert done[:, horizon - 1].all() and not done[:, : horizon - 1].any()
    # The horizon is a time limit: truncated, never terminated, so TD targets bootstrap.
    torch.testing.assert_close(rollout["next", "truncated"], rollout["next", "done"])
    assert not rollout["next", "terminated"].any()
    short = make_env(name, 3, 2, seed=0, max_steps=7)
    assert episode_horizon(short) == 7
    assert short.rollout(20)["next", "done"].shape[1] == 7


@pytest.mark.parametrize("name", SCENARIOS)
def test_seeded_reproducibility(name: str) -> None:
    def run(seed: int) -> TensorDict:
        env = make_env(name, 4, N_ENVS, seed=seed)
        return env.rollout(10, policy=oracle_policy(env))

    first, second, other = run(3), run(3), run(4)
    for key in (("agents", "observation"), ("next", "agents", "reward")):
        assert torch.equal(first[key], second[key])
    assert not torch.equal(first["agents", "observation"], other["agents", "observation"])


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="unknown task"):
        make_env("spread", 4, 2, seed=0)
    with pytest.raises(ValueError, match="at least 2"):
        make_env("formation", 1, 2, seed=0)
    with pytest.raises(ValueError, match="at least 3"):
        make_env("pack", 2, 2, seed=0)
    with pytest.raises(ValueError, match="n_agents must be an int"):
        make_env("line", "4", 2, seed=0)
    with pytest.raises(ValueError, match="unknown navigation scenario kwargs"):
        make_env("navigation", 4, 2, seed=0, collisions=False)
    with pytest.raises(ValueError, match="must be a bool"):
        make_env("formation", 4, 2, seed=0, collisions=1)
    with pytest.raises(ValueError, match="catch_radius"):
        make_env("pack", 4, 2, seed=0, catch_radius=0.0)
    with pytest.raises(ValueError, match="must be a number"):
        make_env("pack", 4, 2, seed=0, catch_bonus="big")
    with pytest.raises(ValueError, match="continuous_actions"):
        make_env("pack", 4, 2, seed=0, mpe_discrete_actions=True)
    with pytest.raises(ValueError, match="num_envs"):
        make_env("pack", 4, 0, seed=0)
    with pytest.raises(ValueError, match="max_steps"):
        make_env("pack", 4, 2, seed=0, max_steps=0)


def test_particle_physics_and_discrete_actions() -> None:
    # From rest, one step of force f gives v = 5 f dt / m = 0.5 f and moves 0.1 v.
    expected = {0: (0, 0), 1: (-0.5, 0), 2: (0.5, 0), 3: (0, -0.5), 4: (0, 0.5)}
    for action, velocity in expected.items():
        env = make_env("formation", 3, 2, seed=0, continuous_actions=False, collisions=False)
        td = env.reset()
        start = td["agents", "observation"][..., 2:4].clone()
        out = env.step(td.update(constant_action(env, action)))["next", "agents", "observation"]
        torch.testing.assert_close(out[..., 0:2], torch.tensor(velocity).float().expand(2, 3, 2))
        torch.testing.assert_close(out[..., 2:4] - start, 0.1 * out[..., 0:2])
    env = make_env("formation", 3, 2, seed=0, collisions=False)
    td = env.reset()
    td = env.step(td.update(constant_action(env, [1.0, -0.5])))
    velocity = td["next", "agents", "observation"][..., 0:2]
    torch.testing.assert_close(velocity, torch.tensor([0.5, -0.25]).expand(2, 3, 2))
    # Drag 0.25 on the next step without force.
    td = env.step(env.step_mdp(td).update(constant_action(env, [0.0, 0.0])))
    torch.testing.assert_close(td["next", "agents", "observation"][..., 0:2], 0.75 * velocity)
    world = scenario_of(env).world
    assert (world.dt, world._drag) == (0.1, 0.25)
    assert all(agent.mass == 1.0 and agent.u_multiplier == 5.0 for agent in world.agents)


def original_mpe_step(pos, vel, control, radius):
    """One world step of the original MPE (Lowe et al. 2017), written out with numpy."""
    force = 5.0 * control
    for a in range(len(pos)):
        for b in range(a + 1, len(pos)):
            delta = pos[a] - pos[b]
            distance = np.sqrt((delta**2).sum())
            penetration = np.logaddexp(0, -(distance - 2 * radius) / 1e-3) * 1e-3
            force[a] += 100.0 * delta / distance * penetration
            force[b] -= 100.0 * delta / distance * penetration
    vel = 0.75 * vel + 0.1 * force
    return pos + 0.1 * vel, vel


def test_trajectories_match_original_mpe_physics_with_collisions() -> None:
    n = 10
    env = make_env("navigation", n, 1, seed=3)
    td = env.reset()
    pos = scenario_of(env).agent_positions()[0].double().numpy()
    vel = np.zeros((n, 2))
    rng = np.random.default_rng(0)
    collisions = 0.0
    for _ in range(25):
        control = rng.uniform(-1, 1, (n, 2))
        td["agents", "action"] = torch.tensor(control, dtype=torch.float32).unsqueeze(0)
        out = env.step(td)
        pos, vel = original_mpe_step(pos, vel, control, 0.15)
        obs = out["next", "agents", "observation"][0].double().numpy()
        np.testing.assert_allclose(obs[:, 0:2], vel, atol=1e-5)
        np.testing.assert_allclose(obs[:, 2:4], pos, atol=1e-5)
        collisions += out["next", "agents", "info", "collisions"][0, 0, 0].item()
        td = env.step_mdp(out)
    assert collisions > 0, "the comparison should include contacts"


def test_collision_switch() -> None:
    for name in ("formation", "line"):
        assert all(
            agent.collide for agent in scenario_of(make_env(name, 3, 1, seed=0)).world.agents
        )
        quiet = make_env(name, 3, 1, seed=0, collisions=False)
        assert not any(agent.collide for agent in scenario_of(quiet).world.agents)


def reference_formation_reward(positions: np.ndarray, landmark: np.ndarray) -> tuple[float, bool]:
    """Agarwal et al.'s simple_formation reward, written independently with numpy/scipy."""
    n = len(positions)
    relative = positions - landmark
    theta = np.arctan2(relative[:, 1], relative[:, 0]) % (2 * np.pi)
    angles = theta.min() + np.arange(n) * 2 * np.pi / n
    targets = landmark + 0.5 * np.stack([np.cos(angles), np.sin(angles)], -1)
    cost = np.linalg.norm(positions[:, None] - targets[None], axis=-1)
    rows, cols = linear_sum_assignment(cost)
    distances = cost[rows, cols]
    return -np.clip(distances, 0, 2).mean(), bool((distances < 0.05).all())


def test_formation_reward_matches_reference() -> None:
    env = make_env("formation", 5, 16, seed=2)
    rollout = env.rollout(8)
    obs = rollout["next", "agents", "observation"].double().numpy()
    reward = rollout["next", "agents", "reward"][..., 0, 0].numpy()
    for b in range(16):
        for t in range(8):
            positions = obs[b, t, :, 2:4]
            landmark = positions[0] + obs[b, t, 0, 4:6]
            expected, _ = reference_formation_reward(positions, landmark)
            assert reward[b, t] == pytest.approx(expected, abs=1e-5)


def test_navigation_reward_and_info() -> None:
    n = 4
    env = make_env("navigation", n, 16, seed=5, collision_penalty=2.0)
    rollout = env.rollout(10)
    obs = rollout["next", "agents", "observation"].double()
    positions = obs[..., 2:4]
    landmarks = positions[..., :1, :] + obs[..., 0, 4 : 4 + 2 * n].unflatten(-1, (n, 2))
    closest = torch.cdist(landmarks, positions).min(-1).values  # [B, T, K]
    separation = torch.cdist(positions, positions)
    pairs = ((separation < 0.3).sum((-2, -1)) - n).double() / 2
    expected = -closest.sum(-1) - 2.0 * pairs
    torch.testing.assert_close(
        rollout["next", "agents", "reward"][..., 0, 0].double(), expected, atol=1e-5, rtol=0
    )
    info = rollout["next", "agents", "info"]
    torch.testing.assert_close(info["collisions"][..., 0, 0].double(), pairs)
    torch.testing.assert_close(
        info["distance"][..., 0, 0].double(), closest.mean(-1), atol=1e-6, rtol=0
    )
    others = obs[..., 4 + 2 * n :].unflatten(-1, (n - 1, 2))
    torch.testing.assert_close(others[..., 0, 0, :], positions[..., 1, :] - positions[..., 0, :])
    torch.testing.assert_close(others[..., 1, 0, :], positions[..., 0, :] - positions[..., 1, :])


def test_line_layout() -> None:
    n = 5
    env = make_env("line", n, 256, seed=0)
    env.reset()
    scenario = scenario_of(env)
    start, end = scenario.landmark_pos[:, 0], scenario.landmark_pos[:, 1]
    assert (start.abs() <= 0.25).all() and (end.abs() < 1).all()
    torch.testing.assert_close(
        torch.linalg.vector_norm(end - start, dim=-1), torch.full((256,), 1.25)
    )
    gaps = torch.linalg.vector_norm(scenario.target_pos.diff(dim=1), dim=-1)
    torch.testing.assert_close(gaps, torch.full((256, n - 1), 1.25 / (n - 1)))
    torch.testing.assert_close(scenario.target_pos[:, 0], start)
    torch.testing.assert_close(scenario.target_pos[:, -1], end)


def test_pack_observations_catch_and_respawn() -> None:
    env = make_env("pack", 4, 64, seed=0)
    td = env.reset()
    obs = td["agents", "observation"]
    scenario = scenario_of(env)
    torch.testing.assert_close(
        obs[:, :2, 4:6], scenario.landmark_pos.unsqueeze(1) - obs[:, :2, 2:4]
    )
    assert torch.all(obs[:, :2, 6] == 1) and torch.all(obs[:, 2:, 4:] == 0)
    policy = oracle_policy(env)
    for _ in range(50):
        before = scenario.landmark_pos.clone()
        td = env.step(policy(td))
        caught = td["next", "agents", "info", "caught"][:, 0, 0] > 0
        reward = td["next", "agents", "reward"][:, 0, 0]
        mean_distance = td["next", "agents", "info", "mean_distance"][:, 0, 0]
        torch.testing.assert_close(reward, -mean_distance + 10.0 * caught.float())
        moved = torch.linalg.vector_norm(scenario.landmark_pos - before, dim=-1)
        assert torch.all(moved[caught] >= 0.5) and torch.all(moved[~caught] == 0)
        assert torch.all(td["next", "agents", "info", "max_distance"][caught, 0, 0] < 0.25)
        td = env.step_mdp(td)
        if caught.any():
            break
    assert caught.any()


def test_pack_respawn_falls_back_to_the_farthest_candidate() -> None:
    # With 2 * catch_radius = 2, most draws of 16 candidates hold none far enough.
    env = make_env("pack", 4, 512, seed=0, catch_radius=1.0)
    env.reset()
    scenario = scenario_of(env)
    before = scenario.landmark_pos.clone()
    scenario._respawn(torch.ones(512, dtype=torch.bool))
    moved = torch.linalg.vector_norm(scenario.landmark_pos - before, dim=-1)
    # The farthest of 16 uniform points; the last of them would move 1.04 on average.
    assert moved.mean() > 1.6


def test_partial_reset_keeps_other_envs() -> None:
    for name in SCENARIOS:
        env = make_env(name, 4, 3, seed=0)
        td = env.step_mdp(env.rollout(3, policy=oracle_policy(env))[:, -1])
        before = td["agents", "observation"].clone()
        td["_reset"] = torch.tensor([[False], [True], [False]])
        after = env.reset(td)["agents", "observation"]
        assert torch.equal(after[0], before[0]) and torch.equal(after[2], before[2])
        assert not torch.equal(after[1], before[1])
        # The simulator agrees with the observation of the reset environment.
        torch.testing.assert_close(after[1, :, 2:4], scenario_of(env).agent_positions()[1])


@pytest.mark.parametrize("name", ["navigation", "formation", "line", "pack"])
def test_terminate_on_success(name: str) -> None:
    env = make_env(name, 4, 8, seed=0, terminate_on_success=True)
    rollout = env.rollout(
        episode_horizon(env), policy=oracle_policy(env), break_when_any_done=False
    )
    done = rollout["next", "done"][..., 0]
    assert done[:, :-1].any(), "the oracle should succeed before the horizon"
    # Success is a real terminal state; the time limit is not.
    terminated = rollout["next", "terminated"][..., 0]
    truncated = rollout["next", "truncated"][..., 0]
    assert terminated[:, :-1].any()
    assert not (terminated & truncated).any()
    metrics = evaluate(oracle_policy(env), env, 8)
    success_metric = "targets_caught" if name == "pack" else "success"
    assert metrics[success_metric]["mean"] >= 0.75


@pytest.mark.parametrize("name", SCENARIOS)
def test_evaluate_returns_the_task_metrics(name: str) -> None:
    env = make_env(name, 3, 4, seed=0)
    metrics = evaluate(oracle_policy(env), env, 6)  # two rounds of 4 environments
    assert tuple(metrics) == METRICS[name]
    assert PRIMARY_METRIC[name] in metrics
    for value in metrics.values():
        assert set(value) == {"mean", "std"}
        assert all(isinstance(v, float) and math.isfinite(v) for v in value.values())
    with pytest.raises(ValueError, match="episodes"):
        evaluate(oracle_policy(env), env, 0)


def test_evaluate_time_and_success_definitions() -> None:
    env = make_env("formation", 4, 16, seed=1)
    metrics = evaluate(oracle_policy(env), env, 16)
    assert metrics["success"]["mean"] == 1.0 and 1 <= metrics["time"]["mean"] < 50
    idle = evaluate(lambda td: td.update(constant_action(env, [0.0, 0.0])), env, 16)
    assert idle["success"]["mean"] == 0.0 and idle["time"] == {"mean": 50.0, "std": 0.0}
