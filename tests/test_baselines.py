"""Baselines (MADDPG, IPPO) and CDC's ablation switches run through the same trainer."""

from __future__ import annotations

import json
import math

import pytest

from torchrl_cdc.training import cli, load_run, make_run_env


@pytest.mark.parametrize("algorithm", ["maddpg", "ippo"])
@pytest.mark.parametrize("actions", ["continuous", "discrete"])
def test_baseline_tiny_run(tmp_path, algorithm, actions):
    out = tmp_path / f"{algorithm}_{actions}"
    extra = ["--steps-per-batch", "30"] if algorithm == "ippo" else []
    report = cli.main(
        ["maddpg", "ippo"],
        "test",
        [
            "--algorithm",
            algorithm,
            "--preset",
            "tiny",
            "--out",
            str(out),
            "--actions",
            actions,
            *extra,
        ],
    )
    assert report["algorithm"] == algorithm
    saved = json.loads((out / "eval.json").read_text())
    assert saved["algorithm"] == algorithm and saved["frames"] == report["frames"] >= 3_000
    assert all(math.isfinite(v["mean"]) for v in saved["metrics"].values()), saved["metrics"]
    # The kept policy acts in the run's own action space: (straight-through, float) one-hot
    # choices of VMAS's 5 moves, or forces within the bounds.
    env = make_run_env(out, 2, seed=0)
    action = env.rollout(3, load_run(out, env).policy)["agents", "action"].detach()
    if actions == "discrete":
        assert ((action == 0) | (action == 1)).all() and (action.sum(-1) == 1).all()
    else:
        assert env.full_action_spec["agents", "action"].is_in(action[:, 0])


@pytest.mark.parametrize(
    "flags",
    [
        ["--weighting", "softmax"],
        ["--weighting", "mean"],
        ["--weighting", "knn"],
        ["--weighting", "self"],
        ["--weighting", "heat_fixed", "--fixed-time", "2.0"],
        ["--critic", "mlp"],
        ["--delta", "0.01"],
        ["--time-step", "1.0"],
    ],
)
def test_cdc_ablation_switches(tmp_path, flags):
    out = tmp_path / "ablation"
    cli.main(["cdc"], "test", ["--preset", "tiny", "--out", str(out), "--frames", "1500", *flags])
    config = json.loads((out / "config.json").read_text())["algorithm_config"]
    name = flags[0].lstrip("-").replace("-", "_")
    expected = type(config[name])(flags[1])
    assert config[name] == expected
    # ... and the recipe built from that record (what a resume trains) is the ablation.
    from torchrl_cdc.modules import MessageWeighting, MLPQNetwork

    recipe = cli.trainer_from_flags(["cdc"], ["--resume", str(out)]).recipe
    (weighting,) = [m for m in recipe.actor.modules() if isinstance(m, MessageWeighting)]
    assert weighting.weighting == (flags[1] if flags[0] == "--weighting" else "heat")
    if "--fixed-time" in flags:
        assert weighting.p == 2.0
    assert weighting.delta == (0.01 if flags[0] == "--delta" else 0.05)
    mlp_critics = [m for m in recipe.critic.modules() if isinstance(m, MLPQNetwork)]
    assert len(mlp_critics) == (flags[0] == "--critic")
    if flags[0] == "--critic":
        # An MLP-critic policy still runs with another team size (its critic is not needed),
        # and the loaded run reports the config it was trained with.
        from torchrl_cdc.training.run_loader import load_run, make_run_env

        loaded = load_run(out, make_run_env(out, 1, seed=0, n_agents=5))
        assert loaded.algorithm_config.critic == "mlp"


def test_time_step_sets_the_actors_search_grid():
    import torch

    from torchrl_cdc.algorithms.cdc import CDCConfig, CDCRecipe
    from torchrl_cdc.envs import make_env

    env = make_env("formation", 3, 2, seed=0)
    recipe = CDCRecipe(env, CDCConfig(time_step=1.0))
    grids = [buffer for name, buffer in recipe.actor.named_buffers() if name.endswith("times")]
    assert len(grids) == 1
    torch.testing.assert_close(grids[0], torch.arange(1.0, 301.0, dtype=grids[0].dtype))
    with pytest.raises(ValueError, match="time_step must be positive"):
        CDCConfig(time_step=0.0).validate()


@pytest.mark.parametrize("config_name", ["CDCConfig", "IPPOHeatKernelConfig"])
def test_the_default_grid_is_0_2_and_a_run_saved_without_one_loads_on_0_05(config_name, tmp_path):
    """The grid is no module state, so a run saved before ``time_step`` existed (when the grid
    was 0.05) must get 0.05 back from its configuration, not today's default."""
    import json

    import torch

    from torchrl_cdc import algorithms
    from torchrl_cdc.algorithms import IPPOHeatKernelRecipe
    from torchrl_cdc.envs import make_env
    from torchrl_cdc.training.run_loader import load_run_configs

    config_cls = getattr(algorithms, config_name)
    assert config_cls().time_step == 0.2
    env = make_env("formation", 3, 2, seed=0)
    if config_cls is algorithms.CDCConfig:
        policy = algorithms.CDCRecipe(env, config_cls(time_step=0.5)).actor
    else:
        policy = IPPOHeatKernelRecipe(env, config_cls(time_step=0.5)).policy
    grids = [buffer for name, buffer in policy.named_buffers() if name.endswith("times")]
    assert len(grids) == 1
    torch.testing.assert_close(grids[0][:2], torch.tensor([0.5, 1.0], dtype=grids[0].dtype))
    saved = config_cls().to_dict()
    del saved["time_step"]
    algorithm = "cdc" if config_cls is algorithms.CDCConfig else "ippo_heat_kernel"
    (tmp_path / "config.json").write_text(
        json.dumps({"algorithm": algorithm, "train": {}, "algorithm_config": saved})
    )
    assert load_run_configs(tmp_path)[2].time_step == 0.05


@pytest.mark.parametrize("algorithm", ["cdc", "maddpg"])
def test_update_reports_gradient_norms_before_clipping(algorithm):
    import math

    import torch

    from torchrl_cdc.algorithms import (
        CDCConfig,
        CDCRecipe,
        MADDPGConfig,
        MADDPGRecipe,
        OffPolicySchedule,
    )
    from torchrl_cdc.envs import make_env

    torch.manual_seed(0)
    env = make_env("formation", 3, 2, seed=0)
    schedule = OffPolicySchedule(batch_size=8, frames_per_update=1, warmup_frames=0)
    config_cls, recipe_cls = {
        "cdc": (CDCConfig, CDCRecipe),
        "maddpg": (MADDPGConfig, MADDPGRecipe),
    }[algorithm]
    max_norm = 1e-6
    recipe = recipe_cls(env, config_cls(max_grad_norm=max_norm, schedule=schedule))
    with torch.no_grad():
        batch = env.rollout(4, policy=recipe.collector_policy)
    before = [
        p.detach().clone() for p in recipe.loss_module.actor_network_params.values(True, True)
    ]
    info = recipe.learn(batch)
    for name in ("grad_norm_actor", "grad_norm_critic"):
        assert math.isfinite(info[name]) and info[name] > max_norm, (name, info[name])
    after = list(recipe.loss_module.actor_network_params.values(True, True))
    # Clipping still applies: Adam's first step moves each weight by about lr whatever the
    # gradient's scale, so check the clipped gradient itself.
    grads = [p.grad for p in recipe.actor_optimizer.param_groups[0]["params"] if p.grad is not None]
    assert torch.linalg.vector_norm(torch.stack([g.norm() for g in grads])) <= max_norm * 1.01
    assert any(not torch.equal(a, b) for a, b in zip(after, before))
    assert all(type(value) is float for value in info.values()), info
    # Per-update diagnostics stay on the device; learn() syncs only the one it reports.
    sampled = recipe.update(recipe.replay_buffer.sample())
    assert sampled.keys() == info.keys()
    assert all(isinstance(value, torch.Tensor) for value in sampled.values()), sampled


@pytest.mark.parametrize("warmup_frames", [0, 30, 100, 250])
def test_one_update_per_frames_per_update_after_any_warmup(warmup_frames):
    import torch

    from torchrl_cdc.algorithms import MADDPGConfig, MADDPGRecipe, OffPolicySchedule
    from torchrl_cdc.envs import make_env

    env = make_env("formation", 3, 10, seed=0)
    schedule = OffPolicySchedule(batch_size=8, frames_per_update=100, warmup_frames=warmup_frames)
    recipe = MADDPGRecipe(env, MADDPGConfig(schedule=schedule))
    counted = []
    recipe.update = lambda batch: counted.append(1) or {}
    with torch.no_grad():
        batch = env.rollout(1, policy=recipe.collector_policy)
    for _ in range(50):  # 500 frames, 10 per batch
        recipe.learn(batch)
    first = max(warmup_frames, 100)
    assert len(counted) == 500 // 100 - first // 100 + 1


@pytest.mark.parametrize("algorithm", ["cdc", "maddpg", "ippo"])
def test_max_grad_norm_must_be_positive_and_inf_turns_clipping_off(algorithm):
    import math

    from torchrl_cdc.algorithms import CDCConfig, IPPOConfig, MADDPGConfig

    config_cls = {"cdc": CDCConfig, "maddpg": MADDPGConfig, "ippo": IPPOConfig}[algorithm]
    for bad in (0.0, -1.0, math.nan):
        with pytest.raises(ValueError, match="max_grad_norm must be positive"):
            config_cls(max_grad_norm=bad).validate()
    config_cls(max_grad_norm=math.inf).validate()


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("buffer_size", 0, "buffer_size must be positive"),
        ("batch_size", -1, "batch_size must be positive"),
        ("frames_per_update", 0, "frames_per_update must be positive"),
        ("warmup_frames", -1, "warmup_frames must be >= 0"),
    ],
)
@pytest.mark.parametrize("algorithm", ["cdc", "maddpg"])
def test_the_replay_schedule_is_checked_before_anything_is_built(algorithm, field, value, message):
    """A zero buffer failed inside the first update, leaving a run folder behind."""
    from dataclasses import replace

    from torchrl_cdc.algorithms import CDCConfig, MADDPGConfig

    config = {"cdc": CDCConfig, "maddpg": MADDPGConfig}[algorithm]()
    config.schedule = replace(config.schedule, **{field: value})
    with pytest.raises(ValueError, match=message):
        config.validate()


@pytest.mark.parametrize(
    "field, value",
    [("message_dim", 0), ("critic_hidden", 0), ("hidden_sizes", (64, 0))],
)
def test_cdc_network_sizes_must_be_positive(field, value):
    from torchrl_cdc.algorithms import CDCConfig

    with pytest.raises(ValueError, match=f"{field} must be positive"):
        CDCConfig(**{field: value}).validate()


@pytest.mark.parametrize(
    "field, value",
    [
        ("message_dim", 0),
        ("strength_hidden_sizes", (0,)),
        ("weighting", "max"),
        ("delta", 1.0),
        ("time_step", -0.2),
    ],
)
@pytest.mark.parametrize("config_name", ["CDCConfig", "IPPOHeatKernelConfig"])
def test_both_communicating_recipes_check_the_communication_settings_alike(
    config_name, field, value
):
    """One set of checks for the graph builder and weighting settings: IPPO's heat-kernel
    variant accepted a phi_s hidden layer of size 0 that CDC refused."""
    import torchrl_cdc.algorithms as algorithms

    with pytest.raises(ValueError, match=field):
        getattr(algorithms, config_name)(**{field: value}).validate()


def test_infinite_max_grad_norm_applies_the_raw_gradient():
    import math

    import torch

    from torchrl_cdc.algorithms import CDCConfig, CDCRecipe, OffPolicySchedule
    from torchrl_cdc.envs import make_env

    torch.manual_seed(0)
    env = make_env("formation", 3, 2, seed=0)
    schedule = OffPolicySchedule(batch_size=8, frames_per_update=1, warmup_frames=0)
    recipe = CDCRecipe(env, CDCConfig(max_grad_norm=math.inf, schedule=schedule))
    with torch.no_grad():
        batch = env.rollout(4, policy=recipe.collector_policy)
    info = recipe.learn(batch)
    grads = [p.grad for p in recipe.actor_optimizer.param_groups[0]["params"] if p.grad is not None]
    applied = float(torch.linalg.vector_norm(torch.stack([g.norm() for g in grads])))
    assert math.isfinite(applied) and applied > 0
    assert applied == pytest.approx(info["grad_norm_actor"], rel=1e-5)


@pytest.mark.parametrize("normalize", [False, True])
def test_ippo_normalize_advantage_reaches_the_loss(normalize):
    from torchrl_cdc.algorithms import IPPOConfig, IPPORecipe
    from torchrl_cdc.envs import make_env

    env = make_env("navigation", 3, 2, seed=0)
    recipe = IPPORecipe(env, IPPOConfig(normalize_advantage=normalize))
    assert recipe.loss_module.normalize_advantage is normalize


def test_ippo_normalize_advantage_flag(tmp_path):
    out = tmp_path / "ippo_norm"
    cli.main(
        ["ippo"],
        "test",
        ["--preset", "tiny", "--steps-per-batch", "30", "--out", str(out), "--normalize-advantage"],
    )
    config = json.loads((out / "config.json").read_text())["algorithm_config"]
    assert config["normalize_advantage"] is True


def test_baseline_episode_draws_without_a_graph(tmp_path, monkeypatch):
    """A baseline has no communication graph: analysis refuses it, ``--gif`` draws the agents."""
    pytest.importorskip("matplotlib")
    from PIL import Image
    from scripts import load_script

    from torchrl_cdc.analysis import rollout_run

    out = tmp_path / "maddpg"
    cli.main(
        ["maddpg", "ippo"], "test", ["--algorithm", "maddpg", "--preset", "tiny", "--out", str(out)]
    )
    with pytest.raises(ValueError, match="MessageWeighting"):
        rollout_run(out, episodes=1, max_steps=2)
    rollout, _ = rollout_run(out, episodes=2, max_steps=4, graph=None)
    assert rollout.heat_kernel is None and rollout.positions.shape == (2, 5, 4, 2)
    with pytest.raises(ValueError, match="without the communication graph"):
        rollout.mean_heat_kernel(0)
    gif = tmp_path / "episode.gif"
    load_script("examples/evaluate.py").main([str(out), "--episodes", "2", "--gif", str(gif)])
    with Image.open(gif) as image:
        assert image.n_frames == 50
    # The analyses that read positions only take baselines too.
    from torchrl_cdc.analysis.transfer import team_size_transfer

    report = team_size_transfer(out, [3], episodes=2)
    assert report["algorithm"] == "maddpg" and report["results"][0]["n_agents"] == 3
    (row,) = load_script("benchmarks/shortfall.py").main(
        [str(out), "--episodes", "2", "--out", str(tmp_path / "shortfall.json")]
    )
    assert row["run"] == "maddpg" and 0 <= row["agents_at_target"] <= 1
    # The heat-kernel benchmark needs graphs: a baseline is a clear error, not a traceback.
    bench = load_script("benchmarks/heat_kernel.py")
    monkeypatch.setattr("sys.argv", ["heat_kernel.py", "--graphs-from", str(out), "--no-write"])
    with pytest.raises(SystemExit, match="does not weight with the stable heat kernel"):
        bench.main()


def _collected_noise(recipe, steps: int, envs: int = 4000):
    """Per-step std of what the collector's exploration adds to a zero action, over ``steps``
    steps of one episode (``is_init`` at the first), after the recipe's anneal so far."""
    import torch
    from tensordict import TensorDict

    n_agents = recipe.exploration_module.spec.shape[0]
    state = TensorDict({"is_init": torch.ones(envs, 1, dtype=torch.bool)}, [envs])
    stds = []
    torch.manual_seed(0)
    for _ in range(steps):
        state["agents", "action"] = torch.zeros(envs, n_agents, 2)
        state = recipe.exploration_module(state)
        stds.append(float(state["agents", "action"].std()))
        state["is_init"] = torch.zeros(envs, 1, dtype=torch.bool)
    return stds


@pytest.mark.parametrize("exploration", ["gaussian", "ou"])
def test_sigma_is_the_collected_noise_std_and_anneals_to_sigma_end(exploration):
    from torchrl_cdc.algorithms.cdc import CDCConfig, CDCRecipe
    from torchrl_cdc.envs import make_env

    env = make_env("formation", 3, 2, seed=0)
    config = CDCConfig(
        exploration=exploration, sigma_init=0.3, sigma_end=0.1, sigma_anneal_frames=1_000
    )
    recipe = CDCRecipe(env, config)
    # OU starts from 0 each episode and settles within about 1 / theta steps.
    late = _collected_noise(recipe, 40)[-10:]
    assert all(0.27 < std < 0.33 for std in late), late
    recipe.after_collection(500)
    assert all(0.18 < std < 0.22 for std in _collected_noise(recipe, 40)[-10:])
    recipe.after_collection(5_000)
    assert all(0.09 < std < 0.11 for std in _collected_noise(recipe, 40)[-10:])


def test_sigma_anneal_frames_must_be_positive():
    from torchrl_cdc.algorithms.cdc import CDCConfig

    with pytest.raises(ValueError, match="sigma_anneal_frames"):
        CDCConfig(sigma_anneal_frames=-5).validate()


@pytest.mark.parametrize("clip_epsilon", [0.0, 1.5, -0.2])
def test_ippo_clip_epsilon_must_be_in_the_open_unit_interval(clip_epsilon):
    from torchrl_cdc.algorithms import IPPOConfig

    with pytest.raises(ValueError, match="clip_epsilon"):
        IPPOConfig(clip_epsilon=clip_epsilon).validate()


@pytest.mark.parametrize("algorithm", ["cdc", "maddpg", "ippo", "ippo_heat_kernel"])
def test_a_recipe_on_an_env_without_the_agents_group_names_what_is_missing(algorithm):
    """A single-agent env raised a bare ``KeyError: 'agents'`` from inside the recipe."""
    from torchrl.testing.mocking_classes import ContinuousActionVecMockEnv

    from torchrl_cdc.algorithms import ALGORITHMS

    spec = ALGORITHMS[algorithm]
    with pytest.raises(ValueError, match=r"'agents' group .* has no \[\('agents', 'observation'\)"):
        spec.recipe_cls(ContinuousActionVecMockEnv(), spec.config_cls())
