"""Loading a saved run: its configurations, its envs, and its trained policy.

The one way every consumer (resume, ``evaluate_run``, the communication analysis, team-size
transfer) reads a run directory: ``config.json`` -> :func:`load_run_configs`; the run's task
settings -> :meth:`TrainConfig.env_factory <torchrl_cdc.training.TrainConfig.env_factory>`;
``checkpoints/<name>`` (``best.pt`` falling back to ``last.pt``) -> :func:`load_run`.
"""

from __future__ import annotations

import dataclasses
import json
import typing
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torchrl.envs import EnvBase

from torchrl_cdc.algorithms import ALGORITHMS
from torchrl_cdc.algorithms.base import GroupSizes, Recipe
from torchrl_cdc.envs import scenario_name, task_of
from torchrl_cdc.training.buffer_io import restore_replay_buffer, saved_buffer_state
from torchrl_cdc.training.checkpoint import load_checkpoint, one_line
from torchrl_cdc.training.config import TrainConfig, usable_device


def _from_dict(cls: type, data: dict[str, Any]) -> Any:
    kwargs = {}
    # A field added after the run was saved takes the value the run was trained with.
    data = {**getattr(cls, "LEGACY_VALUES", {}), **data}
    unknown = sorted(set(data) - {field.name for field in dataclasses.fields(cls)})
    if unknown:
        # Dropped, the run would load (and resume) with today's defaults in their place.
        raise ValueError(
            f"settings {unknown} of {cls.__name__} are unknown to this code (a run saved by "
            "another version of torchrl-cdc?), so the run cannot be rebuilt as it was trained"
        )
    hints = typing.get_type_hints(cls)
    for field in dataclasses.fields(cls):
        if field.name not in data:
            continue
        hint = hints[field.name]
        value = data[field.name]
        if dataclasses.is_dataclass(hint):
            value = _from_dict(hint, value)
        elif typing.get_origin(hint) is tuple:
            value = tuple(value)
        kwargs[field.name] = value
    return cls(**kwargs)


def load_run_configs(run_dir: str | Path) -> tuple[str, TrainConfig, Any, dict[str, Any]]:
    """``(algorithm, train_config, algorithm_config, saved config.json)`` of a run directory."""
    config_path = Path(run_dir) / "config.json"
    if not config_path.is_file():
        raise FileNotFoundError(f"{run_dir} has no config.json: not a torchrl-cdc run directory")
    try:
        saved = json.loads(config_path.read_text())
        algorithm = saved["algorithm"]
        if algorithm not in ALGORITHMS:
            raise ValueError(f"{run_dir} was trained with unknown algorithm {algorithm!r}")
        try:
            train_config = _from_dict(TrainConfig, saved["train"])
            algo_config = _from_dict(ALGORITHMS[algorithm].config_cls, saved["algorithm_config"])
        except ValueError as error:
            raise ValueError(f"{config_path}: {error}") from None
    except (json.JSONDecodeError, KeyError, TypeError) as error:
        raise ValueError(
            f"{config_path} is damaged or not a torchrl-cdc run's configuration "
            f"({type(error).__name__}: {error})"
        ) from None
    return algorithm, train_config, algo_config, saved


@dataclass
class LoadedRun:
    """A trained policy rebuilt from a run directory, with the configs it was trained with."""

    policy: torch.nn.Module
    algorithm: str
    train_config: TrainConfig
    algorithm_config: Any
    checkpoint: Path
    checkpoint_frames: int
    recipe: Recipe | None = None


def run_device(
    train_config: TrainConfig, device: str | torch.device | None = None
) -> str | torch.device:
    """``device``, else the run's own; a CUDA run loads on the CPU where CUDA is unavailable.

    So a policy trained on a GPU can be evaluated and analysed on a laptop without flags.
    """
    if device is not None:
        return usable_device(device)
    if torch.device(train_config.device).type == "cuda" and not torch.cuda.is_available():
        warnings.warn(
            f"the run was trained on {train_config.device!r}, which is unavailable here; "
            "loading it on the CPU",
            stacklevel=3,
        )
        return "cpu"
    return train_config.device


def _check_task(run_dir: Path, train_config: TrainConfig, env: EnvBase) -> None:
    """Refuse an env of another task: with the same observation size its weights would load
    and act, meaninglessly."""
    try:
        env_task = scenario_name(env)
    except ValueError:
        return  # an env of the caller's own making: nothing to compare with
    run_task = task_of(train_config.scenario)
    if env_task != run_task:
        raise ValueError(f"{run_dir} was trained on {run_task}; it cannot act in a {env_task} env")


def load_run(
    run_dir: str | Path,
    env: EnvBase,
    *,
    checkpoint: str = "best.pt",
    device: str | None = None,
    with_recipe: bool = False,
    with_replay_buffer: bool = False,
) -> LoadedRun:
    """Rebuild the greedy policy of ``run_dir`` for ``env`` (any team size) and load its weights.

    ``checkpoint`` names a file in ``run_dir/checkpoints`` (``best.pt``, ``last.pt`` or an
    evaluation's ``policy_<frames>.pt``); a missing ``best.pt`` falls back to ``last.pt``.
    The policy's parameters are shared by all agents, so ``env`` may have another team size
    than the run was trained with (the critic is not needed: a fixed-size MLP critic is
    swapped for the recurrent one).

    ``with_recipe=True`` also restores the whole recipe (critic, targets, optimisers) from the
    checkpoint and returns it as ``LoadedRun.recipe``, for analyses that query the critic; it
    needs a training checkpoint (not a shipped policy-only one) and the run's own team size.
    ``with_replay_buffer=True`` (with ``with_recipe``) also refills the recipe's replay buffer
    with the transitions the checkpoint saved, if it saved any (``last.pt`` of an off-policy
    run does); the buffer stays empty otherwise.
    """
    if with_replay_buffer and not with_recipe:
        raise ValueError(
            "with_replay_buffer=True needs with_recipe=True: the buffer is the recipe's"
        )
    run_dir = Path(run_dir)
    algorithm, train_config, algo_config, _ = load_run_configs(run_dir)
    # The env's device, unless told otherwise: the policy acts in it, and the fallback of
    # run_device was already decided (and warned about) when the env was made.
    device = run_device(train_config, device if device is not None else env.device)
    path = run_dir / "checkpoints" / checkpoint
    if not path.is_file() and checkpoint == "best.pt":
        # A run whose evaluations were all non-finite never wrote best.pt.
        path = run_dir / "checkpoints" / "last.pt"
    if not path.is_file():
        saved = sorted(p.name for p in (run_dir / "checkpoints").glob("*.pt"))
        raise FileNotFoundError(
            f"{run_dir} has no checkpoint {checkpoint!r}; it has: {', '.join(saved) or 'none'}"
        )
    # The env is checked before the checkpoint is read and the recipe built.
    _check_task(run_dir, train_config, env)
    n_agents = GroupSizes.of(env).n_agents
    other_size = n_agents != train_config.n_agents
    if with_recipe and other_size:
        raise ValueError(
            f"{run_dir} was trained with {train_config.n_agents} agents: its critic and "
            f"replay buffer load only with that team size, not {n_agents}"
        )
    state = load_checkpoint(path, map_location=device)
    if not {"policy", "frames_done"} <= state.keys():
        raise ValueError(
            f"{path} is not a torchrl-cdc checkpoint: it has no policy weights "
            f"(its keys: {', '.join(map(str, list(state)[:8])) or 'none'})"
        )
    built_config = algo_config
    if getattr(algo_config, "critic", None) == "mlp" and other_size:
        # The fixed-size critic is not used by the policy; the returned config stays the run's.
        built_config = dataclasses.replace(algo_config, critic="lstm")
    recipe = ALGORITHMS[algorithm].recipe_cls(env, built_config, device=device)
    mismatch = (
        f"{path} does not fit the {algorithm} networks that {run_dir / 'config.json'} describes "
        "(a checkpoint of another algorithm, or of other settings)"
    )
    if with_recipe:
        if "recipe" not in state:
            raise ValueError(
                f"{path} holds the policy only; the critic needs a training checkpoint"
            )
        try:
            recipe.load_state_dict(state["recipe"])
        except RuntimeError as error:
            raise ValueError(f"{mismatch}: {one_line(error)}") from None
        buffer = saved_buffer_state(state, path) if with_replay_buffer else None
        if buffer is not None:
            restore_replay_buffer(recipe.replay_buffer, buffer)
    try:
        recipe.policy.load_state_dict(state["policy"])
    except RuntimeError as error:
        if n_agents == train_config.n_agents:
            raise ValueError(f"{mismatch}: {one_line(error)}") from None
        raise ValueError(
            f"{run_dir}'s policy (trained with {train_config.n_agents} agents) does not fit "
            f"{n_agents} agents on {train_config.scenario}: the task's observation size changes "
            f"with the team size, so its policies do not transfer ({error})"
        ) from None
    recipe.policy.eval()
    return LoadedRun(
        policy=recipe.policy,
        algorithm=algorithm,
        train_config=train_config,
        algorithm_config=algo_config,
        checkpoint=path,
        checkpoint_frames=int(state["frames_done"]),
        recipe=recipe if with_recipe else None,
    )


def make_run_env(
    run_dir: str | Path,
    num_envs: int,
    *,
    seed: int,
    n_agents: int | None = None,
    device: str | None = None,
) -> EnvBase:
    """An env with the run's own task settings (optionally another team size or device)."""
    _, train_config, _, _ = load_run_configs(run_dir)
    device = run_device(train_config, device)
    return train_config.env_factory(num_envs, seed, n_agents=n_agents, device=device)()
