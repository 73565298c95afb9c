"""Construction of the CDC task environments as TorchRL envs (Pesce & Montana, Section 4.1).

:func:`make_env` builds one of the four swarm tasks as a ``torchrl.envs.VmasEnv`` over the
scenario classes of this package, with a ``RewardSum`` transform writing
``("agents", "episode_reward")``. Keys, for ``num_envs`` environments and ``N`` agents:
``("agents", "observation")`` ``[num_envs, N, obs_dim]``, ``("agents", "action")``
(``[num_envs, N, 2]`` forces in ``[-1, 1]``, or ``[num_envs, N, 5]`` one-hot over MPE's 5
discrete actions, the encoding Gumbel-Softmax policies emit),
``("agents", "reward")`` ``[num_envs, N, 1]`` (the team reward, equal for all agents),
``("agents", "info", ...)`` ``[num_envs, N, ...]``, root ``"done"``/``"terminated"``/``"truncated"``
``[num_envs, 1]`` and ``"step_count"``. The horizon truncates episodes (``truncated``); only a
task event (``terminate_on_success``) terminates them, so value targets bootstrap through the
time limit. The name ``"simple_spread_v3"`` builds the PettingZoo (mpe2) counterpart of
Navigation Control instead, see :mod:`.pettingzoo`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

from torchrl.envs import EnvBase, TransformedEnv, VmasEnv
from torchrl.envs.transforms import Compose, RewardSum, StepCounter

from torchrl_cdc.envs.base import SwarmScenario, check_positive_int
from torchrl_cdc.envs.formation import FormationScenario
from torchrl_cdc.envs.line import LineScenario
from torchrl_cdc.envs.navigation import NavigationScenario
from torchrl_cdc.envs.pack import PackScenario
from torchrl_cdc.envs.pettingzoo import (
    PETTINGZOO_SCENARIOS,
    PETTINGZOO_TASKS,
    PettingZooTaskInfo,
    make_pettingzoo_env,
    pettingzoo_info,
)
from torchrl_cdc.keys import AGENTS

SCENARIO_CLASSES: dict[str, type[SwarmScenario]] = {
    scenario.name: scenario
    for scenario in (NavigationScenario, FormationScenario, LineScenario, PackScenario)
}
SCENARIOS: tuple[str, ...] = tuple(SCENARIO_CLASSES)
T = TypeVar("T")


def make_env(
    name: str,
    n_agents: int,
    num_envs: int,
    *,
    seed: int | None,
    device: str = "cpu",
    continuous_actions: bool = True,
    max_steps: int | None = None,
    **scenario_kwargs: Any,
) -> TransformedEnv:
    """Build task ``name`` with ``n_agents`` agents in ``num_envs`` vectorised environments.

    Args:
        name: one of :data:`SCENARIOS` (or ``"simple_spread_v3"`` for mpe2's PettingZoo env).
        n_agents: team size (at least 2; Pack needs 3: two leaders and a member).
        num_envs: number of vectorised environments (the env's batch size).
        seed: seed of the environment's random stream.
        device: torch device of the simulation.
        continuous_actions: 2-D force actions if ``True``, else MPE's 5 discrete actions
            (no-op, -x, +x, -y, +y), one-hot encoded.
        max_steps: episode length; ``None`` uses the paper's (25 for navigation, 50 otherwise).
        **scenario_kwargs: task options, see each scenario's docstring (e.g. ``collisions``,
            ``terminate_on_success``, ``catch_radius``).

    Raises:
        ValueError: unknown task name, invalid team size, unknown or invalid scenario kwargs.
    """
    if name in PETTINGZOO_SCENARIOS:
        return make_pettingzoo_env(
            name,
            n_agents,
            num_envs=num_envs,
            seed=seed,
            device=device,
            continuous_actions=continuous_actions,
            max_steps=max_steps,
            **scenario_kwargs,
        )
    if name not in SCENARIO_CLASSES:
        raise ValueError(
            f"unknown task {name!r}; choose one of {SCENARIOS} or {PETTINGZOO_SCENARIOS}"
        )
    scenario_class = SCENARIO_CLASSES[name]
    if "mpe_discrete_actions" in scenario_kwargs:
        raise ValueError("mpe_discrete_actions is set by continuous_actions; do not pass it")
    config = scenario_class.validate_config(n_agents, scenario_kwargs)
    check_positive_int("num_envs", num_envs)
    if max_steps is not None:
        check_positive_int("max_steps", max_steps)
    base = _vmas_env(scenario_class, n_agents, num_envs, seed, device, continuous_actions, config)
    horizon = scenario_class.horizon if max_steps is None else max_steps
    return TransformedEnv(
        base,
        Compose(
            StepCounter(max_steps=horizon),
            RewardSum(in_keys=[base.reward_key], out_keys=[AGENTS.episode_reward]),
        ),
    )


def _vmas_env(
    scenario_class: type[SwarmScenario],
    n_agents: int,
    num_envs: int,
    seed: int | None,
    device: str,
    continuous_actions: bool,
    config: dict[str, Any],
) -> VmasEnv:
    # The horizon is a time limit, not a terminal state: VMAS's own ``max_steps`` would set
    # ``terminated`` at the last step, and TD targets would then stop bootstrapping at a state the
    # agents cannot tell apart from the others (observations carry no clock). ``StepCounter``
    # marks it ``truncated`` instead, as MPE's training loops did.
    return VmasEnv(
        scenario_class(),
        num_envs=num_envs,
        device=device,
        continuous_actions=continuous_actions,
        categorical_actions=False,
        max_steps=None,
        seed=seed,
        n_agents=n_agents,
        mpe_discrete_actions=not continuous_actions,
        **config,
    )


def task_of(name: str) -> str:
    """The task (one of :data:`SCENARIOS`) that ``make_env(name, ...)`` builds.

    ``"simple_spread_v3"`` is ``"navigation"``; a name of :data:`SCENARIOS` is its own task.
    """
    return PETTINGZOO_TASKS.get(name, name)


def check_vmas_task(name: str, needs: str) -> None:
    """Refuse a task that is not one of the VMAS :data:`SCENARIOS` where ``needs`` (e.g. "the
    drawings") reads the VMAS simulator's state, before any work is done."""
    if name not in SCENARIOS:
        raise ValueError(f"{needs} need a VMAS task ({', '.join(SCENARIOS)}), not {name}")


def scenario_name(env: EnvBase) -> str:
    """The task name (one of :data:`SCENARIOS`) of an env built by :func:`make_env`.

    The PettingZoo ``simple_spread_v3`` env counts as ``"navigation"``.
    """
    return _describe(env, lambda scenario: scenario.name, lambda info: info.task)


def episode_horizon(env: EnvBase) -> int:
    """The fixed episode length of an env built by :func:`make_env`."""
    return _describe(env, lambda _scenario: _step_counter_horizon(env), lambda info: info.horizon)


def _describe(
    env: EnvBase,
    of_vmas: Callable[[SwarmScenario], T],
    of_pettingzoo: Callable[[PettingZooTaskInfo], T],
) -> T:
    """``of_vmas`` of the env's VMAS scenario, or ``of_pettingzoo`` of its PettingZoo task."""
    scenario = _swarm_scenario(env)
    if scenario is not None:
        return of_vmas(scenario)
    info = pettingzoo_info(env)
    if info is not None:
        return of_pettingzoo(info)
    raise ValueError(f"{type(env).__name__} was not built by torchrl_cdc.envs.make_env")


def _step_counter_horizon(env: EnvBase) -> int:
    counter = _step_counter(env)
    if counter is None or counter.max_steps is None:
        raise ValueError("env has no episode horizon (no StepCounter with max_steps)")
    return int(counter.max_steps)


def scenario_of(env: EnvBase) -> SwarmScenario:
    """The live :class:`SwarmScenario` behind a VMAS env built by :func:`make_env`."""
    scenario = _swarm_scenario(env)
    if scenario is None:
        raise ValueError(f"{type(env).__name__} is not a torchrl_cdc VMAS env")
    return scenario


def _base(env: EnvBase) -> EnvBase:
    return env.base_env if isinstance(env, TransformedEnv) else env


def _step_counter(env: EnvBase) -> StepCounter | None:
    if not isinstance(env, TransformedEnv):
        return None
    transforms = env.transform if isinstance(env.transform, Compose) else [env.transform]
    return next((t for t in transforms if isinstance(t, StepCounter)), None)


def _swarm_scenario(env: EnvBase) -> SwarmScenario | None:
    base = _base(env)
    if not isinstance(base, VmasEnv):
        return None
    scenario = base._env.scenario
    return scenario if isinstance(scenario, SwarmScenario) else None
