"""Solvability: scripted oracles solve each task within its horizon, random actions do not.

These bounds (from the issue) also guard the metric code: a metric that never fires, or always
fires, fails one side.
"""

import json

import pytest
from scripts import load_script

from torchrl_cdc.envs import evaluate, make_env, oracle_policy
from torchrl_cdc.training.evaluation import EVALUATION_SEED

EPISODES = 128
SUCCESS_METRIC = {
    "navigation": "success",
    "formation": "success",
    "line": "success",
    "pack": "targets_caught",
}
ORACLE_BOUND = {"navigation": 0.9, "formation": 0.95, "line": 0.95, "pack": 1.0}
RANDOM_BOUND = {"navigation": 0.02, "formation": 0.02, "line": 0.02, "pack": 0.05}
CASES = [
    ("navigation", 4),
    ("navigation", 10),
    ("formation", 4),
    ("formation", 10),
    ("line", 4),
    ("line", 10),
    ("pack", 4),
    ("pack", 8),
]


@pytest.mark.parametrize(("name", "n_agents"), CASES)
def test_oracle_solves_and_random_does_not(name: str, n_agents: int) -> None:
    env = make_env(name, n_agents, EPISODES, seed=11)
    metric = SUCCESS_METRIC[name]
    oracle = evaluate(oracle_policy(env), env, EPISODES)
    random = evaluate(env.rand_action, env, EPISODES)
    assert oracle[metric]["mean"] >= ORACLE_BOUND[name], oracle
    assert random[metric]["mean"] <= RANDOM_BOUND[name], random
    assert oracle["reward"]["mean"] > random["reward"]["mean"]
    if name == "navigation":
        assert oracle["occupied_landmarks"]["mean"] >= 0.95 * n_agents
        assert oracle["distance"]["mean"] < 0.1 < random["distance"]["mean"]
    if name in ("formation", "line"):
        assert oracle["time"]["mean"] < 30 and random["time"]["mean"] == 50
    if name == "pack":
        assert oracle["distance"]["mean"] < random["distance"]["mean"]


@pytest.mark.parametrize("name", ["navigation", "formation", "line", "pack"])
def test_oracle_with_discrete_actions(name: str) -> None:
    # Bang-bang control with MPE's 5 actions is coarser; the tasks stay solvable.
    env = make_env(name, 4, EPISODES, seed=12, continuous_actions=False)
    oracle = evaluate(oracle_policy(env), env, EPISODES)
    random = evaluate(env.rand_action, env, EPISODES)
    metric = SUCCESS_METRIC[name]
    assert oracle[metric]["mean"] >= 0.8 * ORACLE_BOUND[name], oracle
    assert random[metric]["mean"] <= RANDOM_BOUND[name], random


def test_the_oracle_script_records_oracle_and_random_at_both_sizes(tmp_path):
    script = load_script("benchmarks/oracle.py")
    out = tmp_path / "oracle.json"
    rows = script.main(["--episodes", "4", "--scenarios", "line", "--out", str(out)])
    assert [(row["scenario"], row["n_agents"]) for row in rows] == [("line", 4), ("line", 10)]
    for row in rows:
        assert row["oracle"]["success"]["mean"] == 1.0 and row["random"]["success"]["mean"] == 0
        assert row["oracle"]["reward"]["mean"] > row["random"]["reward"]["mean"]
    saved = json.loads(out.read_text())
    assert saved["tasks"] == rows and saved["seed"] == EVALUATION_SEED
    assert "oracle.py" in saved["command"]
    # Random actions come from torch's generator: seeded, the rows are the same every time.
    assert script.policies_on("line", 4, 4, seed=0) == script.policies_on("line", 4, 4, seed=0)
    page = out.with_suffix(".md").read_text()
    assert "| line | 10 | oracle | reward " in page and "| line | 4 | random |" in page
