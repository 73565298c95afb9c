"""torchrl_cdc.analysis.message_probe and benchmarks/message_probe.py on a tiny Line run."""

from __future__ import annotations

import dataclasses
import json

import pytest
import torch
from scripts import load_script
from test_analysis import TINY

from torchrl_cdc.analysis import rollout_run
from torchrl_cdc.analysis.message_probe import fit_probe, line_targets, message_probe, probe_data
from torchrl_cdc.envs import make_env, scenario_of
from torchrl_cdc.keys import AGENTS
from torchrl_cdc.training import cli


@pytest.fixture(scope="module")
def line_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("probe") / "line"
    cli.main(["cdc"], "test", [*TINY, "--scenario", "line", "--out", str(out)])
    return out


def test_line_targets_are_the_scenarios_own():
    env = make_env("line", 5, 3, seed=0)
    env.reset()
    scenario = scenario_of(env)
    landmarks = torch.stack([mark.state.pos for mark in scenario.world.landmarks], 1)
    torch.testing.assert_close(line_targets(landmarks, 5), scenario.target_pos)


def test_probe_rows_pair_each_observation_with_its_message_target_and_rank(line_run):
    rollout, _ = rollout_run(line_run, episodes=3, graph=False, messages=True)
    assert AGENTS.pairwise_message not in rollout.rollout.keys(True)  # never kept: (N, N, F)
    data = probe_data(rollout)
    rows = 3 * 50 * 4
    assert data["observation"].shape == (rows, 8) and data["displacement"].shape == (rows, 2)
    assert data["message"].shape[0] == rows and data["late"].sum() == 3 * 10 * 4
    # An agent's observation holds its own position (indices 2:4): adding the displacement
    # lands on one of the targets, a different one for each agent of a step.
    positions = data["observation"][:, 2:4] + data["displacement"]
    targets = line_targets(rollout.landmarks[:, :50], 4).reshape(-1, 4, 2)
    matched = torch.cdist(positions.view(-1, 4, 2), targets).min(-1)
    assert matched.values.max() < 1e-4
    assert (matched.indices.sort(-1).values == torch.arange(4)).all()
    # Ranks: each step's agents hold 0, 1/3, 2/3 and 1 once each.
    ranks = data["rank"].view(-1, 4).sort(-1).values
    torch.testing.assert_close(ranks, torch.linspace(0, 1, 4).expand_as(ranks))


def test_the_probe_reads_what_its_inputs_hold():
    torch.manual_seed(0)
    signal, noise = torch.rand(3000, 1), torch.rand(3000, 1)
    target = torch.cat((signal, -signal), dim=-1) * 0.5
    train, test = slice(0, 2400), slice(2400, None)
    informed = fit_probe(
        signal[train], target[train], signal[test], target[test], steps=500, seed=0
    )
    blind = fit_probe(noise[train], target[train], noise[test], target[test], steps=500, seed=0)
    # Blind, it can only predict the mean (a mean distance of about 0.18 here).
    assert informed.mean() < 0.03 < 0.15 < blind.mean()


def test_message_probe_reports_both_windows_and_refuses_what_it_cannot_probe(line_run):
    rollout, _ = rollout_run(line_run, episodes=5, graph=False, messages=True)
    result = message_probe(rollout, steps=20)
    for suffix in ("", "_late"):
        for name in ("observation", "with_message", "with_rank"):
            assert 0 <= result[f"within_success_{name}{suffix}"] <= 1
            assert result[f"error_{name}{suffix}"] >= 0
        assert result[f"error_none{suffix}"] >= 0
    without, _ = rollout_run(line_run, episodes=5, graph=False)
    with pytest.raises(ValueError, match="without the messages"):
        message_probe(without)
    with pytest.raises(ValueError, match="not 'formation'"):
        message_probe(dataclasses.replace(rollout, scenario="formation"))
    with pytest.raises(ValueError, match="leave none"):
        message_probe(rollout, held_out=0.99)


def test_message_probe_script(line_run, tmp_path):
    script = load_script("benchmarks/message_probe.py")
    out = tmp_path / "probe.json"
    (row,) = script.main([str(line_run), "--episodes", "5", "--out", str(out)])
    assert row["n_agents"] == 4 and row["run"] == "line"
    payload = json.loads(out.read_text())
    assert payload["runs"] == [row] and "message_probe.py" in payload["command"]
    assert "| `line` | 4 |" in out.with_suffix(".md").read_text()


def test_a_checkpoint_pattern_gives_a_row_per_kept_policy(line_run, tmp_path, capsys):
    script = load_script("benchmarks/message_probe.py")
    kept = sorted(path.name for path in (line_run / "checkpoints").glob("policy_*.pt"))
    assert kept  # the tiny run keeps its evaluation's policy
    out = tmp_path / "over_training.json"
    argv = [str(line_run), "--episodes", "5", "--checkpoint", "policy_*.pt", "--out", str(out)]
    rows = script.main(argv)
    assert [row["frames"] for row in rows] == [int(name[7:-3]) for name in kept]
    with pytest.raises(SystemExit):
        script.main([str(line_run), "--checkpoint", "nothing_*.pt", "--out", str(out)])
    assert "no checkpoint matches 'nothing_*.pt'" in capsys.readouterr().err
