"""Evaluate a saved run, optionally with another team size than it was trained with."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from torchrl_cdc.algorithms import ALGORITHMS
from torchrl_cdc.envs import evaluate, make_env
from torchrl_cdc.training.checkpoint import load_checkpoint
from torchrl_cdc.training.cli import load_run_configs


def evaluate_run(
    run_dir: str | Path,
    *,
    n_agents: int | None = None,
    episodes: int = 100,
    checkpoint: str = "best.pt",
    seed: int = 12_345,
    device: str | None = None,
) -> dict[str, Any]:
    """Greedy evaluation of ``run_dir/checkpoints/<checkpoint>`` on ``episodes`` episodes.

    The policy's parameters are shared by all agents, so ``n_agents`` may differ from the
    training team size (the critic is not needed and not loaded).
    """
    run_dir = Path(run_dir)
    if episodes <= 0:
        raise ValueError(f"episodes must be positive, got {episodes}")
    algorithm, train_config, algo_config, _ = load_run_configs(run_dir)
    team = n_agents if n_agents is not None else train_config.n_agents
    device = device or train_config.device
    env = make_env(
        train_config.scenario,
        team,
        episodes,
        seed=seed,
        device=device,
        continuous_actions=train_config.continuous_actions,
        max_steps=train_config.max_steps,
        **train_config.scenario_kwargs,
    )
    path = run_dir / "checkpoints" / checkpoint
    if not path.is_file():
        path = run_dir / "checkpoints" / "last.pt"
    state = load_checkpoint(path, map_location=device)
    if getattr(algo_config, "critic", None) == "mlp" and team != train_config.n_agents:
        algo_config.critic = "lstm"  # the fixed-size critic is not used for evaluation
    recipe = ALGORITHMS[algorithm].recipe_cls(env, algo_config, device=device)
    recipe.policy.load_state_dict(state["policy"])
    with torch.no_grad():
        metrics = evaluate(recipe.policy, env, episodes)
    return {
        "run": str(run_dir),
        "algorithm": algorithm,
        "scenario": train_config.scenario,
        "trained_n_agents": train_config.n_agents,
        "n_agents": team,
        "episodes": episodes,
        "checkpoint": path.name,
        "checkpoint_frames": int(state["frames_done"]),
        "metrics": metrics,
    }
