"""Evaluate a saved run, optionally with another team size than it was trained with."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from torchrl_cdc.algorithms.base import GroupSizes
from torchrl_cdc.envs import evaluate
from torchrl_cdc.training.run_loader import load_run, make_run_env

# The seed of every evaluation of a saved run (evaluate_run, the analyses, the transfer tables),
# so that they all see the same episodes. Training's own final evaluation (eval.json) uses the
# run's seed + 20,000 instead, so its numbers differ from these by episode noise.
EVALUATION_SEED = 12_345


def evaluate_run(
    run_dir: str | Path,
    *,
    n_agents: int | None = None,
    episodes: int = 100,
    checkpoint: str = "best.pt",
    seed: int = EVALUATION_SEED,
    device: str | None = None,
) -> dict[str, Any]:
    """Greedy evaluation of ``run_dir/checkpoints/<checkpoint>`` on ``episodes`` episodes.

    The policy's parameters are shared by all agents, so ``n_agents`` may differ from the
    training team size (the critic is not needed and not loaded).
    """
    run_dir = Path(run_dir)
    if episodes <= 0:
        raise ValueError(f"episodes must be positive, got {episodes}")
    env = make_run_env(run_dir, episodes, seed=seed, n_agents=n_agents, device=device)
    loaded = load_run(run_dir, env, checkpoint=checkpoint, device=device)
    with torch.no_grad():
        metrics = evaluate(loaded.policy, env, episodes)
    train_config = loaded.train_config
    return {
        "run": str(run_dir),
        "algorithm": loaded.algorithm,
        "scenario": train_config.scenario,
        "trained_n_agents": train_config.n_agents,
        "n_agents": GroupSizes.of(env).n_agents,
        "episodes": episodes,
        "checkpoint": loaded.checkpoint.name,
        "checkpoint_frames": loaded.checkpoint_frames,
        "metrics": metrics,
    }
