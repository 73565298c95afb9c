"""PettingZoo path: mpe2's ``simple_spread_v3`` (the MPE Navigation Control) as a TorchRL env.

The issue asks that CDC also run on PettingZoo environments. :func:`make_pettingzoo_env` wraps
mpe2's parallel ``simple_spread_v3`` in TorchRL's ``PettingZooWrapper`` with the keys of the VMAS
tasks, so a trainer written for :func:`torchrl_cdc.envs.make_env` runs on it unchanged:

* one group ``"agents"`` (``agent_0`` ... ``agent_{N-1}``): ``("agents", "observation")``
  ``[num_envs, N, 6N]`` (mpe2's ``[vel, pos, landmarks - pos, others - pos, others' comm]``),
  ``("agents", "action")``, ``("agents", "reward")`` ``[num_envs, N, 1]``, root ``"done"``;
* a leading batch dimension of ``num_envs`` environments, stepped one after the other by a
  ``SerialEnv`` (PettingZoo envs are not vectorised);
* a ``RewardSum`` transform writing ``("agents", "episode_reward")``.

Differences from the VMAS tasks, kept because they are mpe2's definition: mpe2 updates positions
before velocities (the original MPE, and our VMAS tasks, after), so trajectories differ slightly;
continuous actions are mpe2's 5-D ``Box(0, 1)`` (no-op, -x, +x, -y, +y intensities) instead of a 2-D
force (discrete actions are the same 5 choices, one-hot encoded as on the VMAS tasks); the reward is
mpe2's, ``(1 - local_ratio) * global + local_ratio * own collisions`` (mpe2's default
``local_ratio=0.5``, so agents' rewards differ when they collide; pass ``local_ratio=0.0`` for a
shared reward without the collision term).
:func:`torchrl_cdc.envs.evaluate` treats the env as Navigation Control and computes its metrics
from the observations.

mpe2 and pettingzoo are optional dependencies (``pip install torchrl-cdc[pettingzoo]``).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import Any

from torchrl.envs import EnvBase, SerialEnv, TransformedEnv
from torchrl.envs.transforms import RewardSum

from torchrl_cdc.envs.base import check_positive_int
from torchrl_cdc.keys import AGENTS, GROUP

PETTINGZOO_SCENARIOS: tuple[str, ...] = ("simple_spread_v3",)
PETTINGZOO_TASKS = {"simple_spread_v3": "navigation"}
_DEFAULT_HORIZON = {"simple_spread_v3": 25}
_KWARG_DEFAULTS: dict[str, Any] = {"local_ratio": 0.5, "terminate_on_success": False}
SIMPLE_SPREAD_AGENT_RADIUS = 0.15  # mpe2 simple_spread's agent.size
_INFO_ATTRIBUTE = "_torchrl_cdc_pettingzoo"


@dataclass(frozen=True)
class PettingZooTaskInfo:
    """What :func:`~torchrl_cdc.envs.evaluate` needs to know about a PettingZoo env."""

    name: str
    task: str
    n_agents: int
    horizon: int
    agent_radius: float


def make_pettingzoo_env(
    name: str = "simple_spread_v3",
    n_agents: int = 3,
    *,
    seed: int | None,
    num_envs: int = 1,
    device: str = "cpu",
    continuous_actions: bool = True,
    max_steps: int | None = None,
    **scenario_kwargs: Any,
) -> TransformedEnv:
    """mpe2's ``name`` parallel env with ``n_agents`` agents, in the ``("agents", ...)`` layout.

    Args:
        name: ``"simple_spread_v3"``.
        n_agents: number of agents (and landmarks), at least 2.
        seed: seed of environment ``i`` is ``seed + i`` (``None``: unseeded).
        num_envs: batch size; the environments run one after the other.
        device: device of the output tensors.
        continuous_actions: mpe2's 5-D continuous actions if ``True``, else its 5 discrete ones
            (one-hot).
        max_steps: episode length (mpe2's ``max_cycles``); ``None`` means 25.
        **scenario_kwargs: ``local_ratio`` (default 0.5) and ``terminate_on_success``
            (default ``False``), passed to mpe2.

    Raises:
        ImportError: mpe2/pettingzoo is not installed.
        ValueError: unknown name, invalid team size, unknown or invalid kwargs.
    """
    options = _checked_options(name, n_agents, num_envs, max_steps, scenario_kwargs)
    _require_mpe2()
    horizon = _DEFAULT_HORIZON[name] if max_steps is None else max_steps
    makers = [
        partial(
            _make_wrapper,
            name=name,
            n_agents=n_agents,
            seed=None if seed is None else seed + i,
            device=device,
            continuous_actions=continuous_actions,
            max_cycles=horizon,
            **options,
        )
        for i in range(num_envs)
    ]
    base = SerialEnv(num_envs, makers, device=device)
    info = PettingZooTaskInfo(
        name, PETTINGZOO_TASKS[name], n_agents, horizon, SIMPLE_SPREAD_AGENT_RADIUS
    )
    setattr(base, _INFO_ATTRIBUTE, info)
    return TransformedEnv(
        base, RewardSum(in_keys=[AGENTS.reward], out_keys=[AGENTS.episode_reward])
    )


def _checked_options(
    name: str,
    n_agents: Any,
    num_envs: Any,
    max_steps: Any,
    scenario_kwargs: dict[str, Any],
) -> dict[str, Any]:
    """Check the arguments; return the task options merged with their defaults."""
    if name not in PETTINGZOO_SCENARIOS:
        raise ValueError(f"unknown PettingZoo task {name!r}; choose one of {PETTINGZOO_SCENARIOS}")
    if isinstance(n_agents, bool) or not isinstance(n_agents, int) or n_agents < 2:
        raise ValueError(f"{name} needs an int n_agents >= 2, got {n_agents!r}")
    unknown = sorted(set(scenario_kwargs) - set(_KWARG_DEFAULTS))
    if unknown:
        raise ValueError(f"unknown {name} kwargs {unknown}; valid ones: {sorted(_KWARG_DEFAULTS)}")
    for label, value in (("num_envs", num_envs), ("max_steps", max_steps)):
        if value is not None:
            check_positive_int(label, value)
    # Checked here because mpe2 takes any value: a string "false" would be truthy, and a ratio
    # outside [0, 1] fails deep in its reward code with a bare AssertionError.
    options = {**_KWARG_DEFAULTS, **scenario_kwargs}
    terminate, ratio = options["terminate_on_success"], options["local_ratio"]
    if not isinstance(terminate, bool):
        raise ValueError(f"{name}: terminate_on_success must be a bool, got {terminate!r}")
    if isinstance(ratio, bool) or not isinstance(ratio, (int, float)) or not 0 <= ratio <= 1:
        raise ValueError(f"{name}: local_ratio must be a number in [0, 1], got {ratio!r}")
    return options


def _require_mpe2() -> None:
    try:
        import mpe2  # noqa: F401
    except ImportError as error:
        raise ImportError(
            "the PettingZoo path needs mpe2: pip install 'torchrl-cdc[pettingzoo]'"
        ) from error


def pettingzoo_info(env: EnvBase) -> PettingZooTaskInfo | None:
    """The task description attached by :func:`make_pettingzoo_env`, or ``None``."""
    base = env.base_env if isinstance(env, TransformedEnv) else env
    return base.__dict__.get(_INFO_ATTRIBUTE)


def _make_wrapper(
    *,
    name: str,
    n_agents: int,
    seed: int | None,
    device: str,
    continuous_actions: bool,
    max_cycles: int,
    local_ratio: float,
    terminate_on_success: bool,
) -> EnvBase:
    from mpe2 import simple_spread_v3
    from torchrl.envs import PettingZooWrapper

    modules = {"simple_spread_v3": simple_spread_v3}
    parallel = modules[name].parallel_env(
        N=n_agents,
        local_ratio=local_ratio,
        max_cycles=max_cycles,
        continuous_actions=continuous_actions,
        terminate_on_success=terminate_on_success,
    )
    return PettingZooWrapper(
        parallel,
        group_map={GROUP: [f"agent_{i}" for i in range(n_agents)]},
        seed=seed,
        device=device,
        categorical_actions=False,
    )
