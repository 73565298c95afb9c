"""Policies trained by this project and shipped with the package.

Each entry is a folder ``<name>/`` holding what :func:`torchrl_cdc.training.load_run` reads: the
run's ``config.json``, ``checkpoints/best.pt`` with the policy's weights alone (no critic,
optimiser or replay buffer), and the ``eval.json`` its training run ended with. They are
written by ``benchmarks/export_pretrained.py`` from a finished run.

    >>> from torchrl_cdc.pretrained import available, load_pretrained
    >>> loaded, env = load_pretrained("formation_N4", num_envs=8)  # doctest: +SKIP
    >>> rollout = env.rollout(50, loaded.policy)  # doctest: +SKIP
"""

from __future__ import annotations

from pathlib import Path

from torchrl.envs import EnvBase

from torchrl_cdc.training.evaluation import EVALUATION_SEED
from torchrl_cdc.training.run_loader import LoadedRun, load_run, make_run_env

PRETRAINED_DIR = Path(__file__).resolve().parent


def available() -> list[str]:
    """The names of the shipped policies."""
    return sorted(p.name for p in PRETRAINED_DIR.iterdir() if (p / "config.json").is_file())


def pretrained_run_dir(name: str) -> Path:
    """The folder of the shipped policy ``name`` (a run directory ``load_run`` accepts)."""
    folder = PRETRAINED_DIR / name
    if not (folder / "config.json").is_file():
        raise ValueError(
            f"no pretrained policy {name!r}; available: {', '.join(available()) or 'none'}"
        )
    return folder


def load_pretrained(
    name: str,
    *,
    n_agents: int | None = None,
    num_envs: int = 1,
    seed: int = EVALUATION_SEED,
    device: str | None = None,
) -> tuple[LoadedRun, EnvBase]:
    """The shipped policy ``name`` and an env of its task (optionally another team size)."""
    folder = pretrained_run_dir(name)
    env = make_run_env(folder, num_envs, seed=seed, n_agents=n_agents, device=device)
    return load_run(folder, env, device=device), env


__all__ = ["PRETRAINED_DIR", "available", "load_pretrained", "pretrained_run_dir"]
