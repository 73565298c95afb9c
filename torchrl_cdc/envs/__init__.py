"""The CDC swarm tasks (Pesce & Montana, Section 4.1) as vectorised VMAS scenarios for TorchRL.

* :func:`make_env` builds ``navigation``, ``formation``, ``line`` or ``pack`` (:data:`SCENARIOS`)
  as a ``VmasEnv`` with a ``RewardSum`` transform, one agent group ``"agents"``, a shared team
  reward and the particle environment's physics; ``"simple_spread_v3"`` builds mpe2's PettingZoo
  Navigation Control with the same keys (:func:`make_pettingzoo_env`).
* :func:`evaluate` runs complete episodes and returns the paper's metrics for the task;
  :data:`PRIMARY_METRIC` names the one to select models on; :func:`scenario_name` recovers the
  task of an env, :func:`task_of` that of a ``make_env`` name.
* :func:`oracle_policy` is a scripted policy with privileged information for each task.

Formation and Line Control follow Agarwal, Kumar & Sycara (2019); Navigation Control is MPE's
``simple_spread``; Dynamic Pack Control is specified in :mod:`torchrl_cdc.envs.pack`.
"""

from torchrl_cdc.envs.assignment import matched_costs, min_cost_assignment
from torchrl_cdc.envs.base import SwarmScenario
from torchrl_cdc.envs.formation import FormationScenario
from torchrl_cdc.envs.line import LineScenario
from torchrl_cdc.envs.make_env import (
    SCENARIO_CLASSES,
    SCENARIOS,
    check_vmas_task,
    episode_horizon,
    make_env,
    scenario_name,
    scenario_of,
    task_of,
)
from torchrl_cdc.envs.metrics import METRICS, PRIMARY_METRIC, evaluate
from torchrl_cdc.envs.navigation import NavigationScenario
from torchrl_cdc.envs.oracles import oracle_policy
from torchrl_cdc.envs.pack import PackScenario
from torchrl_cdc.envs.pettingzoo import PETTINGZOO_SCENARIOS, make_pettingzoo_env

__all__ = [
    "METRICS",
    "PETTINGZOO_SCENARIOS",
    "PRIMARY_METRIC",
    "SCENARIOS",
    "SCENARIO_CLASSES",
    "FormationScenario",
    "LineScenario",
    "NavigationScenario",
    "PackScenario",
    "SwarmScenario",
    "check_vmas_task",
    "episode_horizon",
    "evaluate",
    "make_env",
    "make_pettingzoo_env",
    "matched_costs",
    "min_cost_assignment",
    "oracle_policy",
    "scenario_name",
    "scenario_of",
    "task_of",
]
