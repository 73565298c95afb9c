"""Long learning checks (``pytest -m slow`` / ``make test-slow``); excluded from CI's default run.

They train for real and take minutes to tens of minutes on a 2-core CPU.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from scripts import load_script

from torchrl_cdc.envs import evaluate, make_env
from torchrl_cdc.training import cli

pytestmark = pytest.mark.slow


def random_policy_reward(scenario: str, n_agents: int) -> float:
    env = make_env(scenario, n_agents, 50, seed=123)
    return evaluate(lambda td: env.rand_action(td), env, 50)["reward"]["mean"]


def test_demo_budget_learns_formation(tmp_path):
    """The README's demo (300k frames) ends off Formation's reward plateau, where the team has
    gathered but not spread out: what the README says of it ("ends about where learning
    starts"), and far above the random policy."""
    report = cli.main(["cdc"], "slow test", ["--preset", "demo", "--out", str(tmp_path / "demo")])
    reward = report["metrics"]["reward"]["mean"]
    plateau = load_script("benchmarks/plateau_escape.py").PLATEAU_REWARD
    assert reward > plateau, (reward, "random policy", random_policy_reward("formation", 4))


def test_formation_success_at_paper_budget(tmp_path):
    """Issue target: success >= 0.9 on Formation N=4 within 2.5M frames (the default budget).

    On a machine whose sessions are shorter than the run, set ``CDC_SLOW_RUN_DIR``: the run
    lives there, and the next invocation resumes it instead of starting over.
    """
    run_dir = Path(os.environ.get("CDC_SLOW_RUN_DIR") or tmp_path / "full")
    if (run_dir / "config.json").exists():
        argv = ["--resume", str(run_dir)]
    else:
        argv = ["--scenario", "formation", "--out", str(run_dir)]
    report = cli.main(["cdc"], "slow test", argv)
    # A run resumed from CDC_SLOW_RUN_DIR must be this test's run: Formation, 4 agents, the
    # defaults (no preset) at the default budget.
    config = json.loads((run_dir / "config.json").read_text())
    assert (report["scenario"], report["n_agents"], report["frames"]) == ("formation", 4, 2_500_000)
    assert report["algorithm"] == "cdc" and "--preset" not in config["command"], config["command"]
    assert report["metrics"]["success"]["mean"] >= 0.9
