"""torchrl_cdc.analysis.message_probe and benchmarks/message_probe.py on a tiny Line run."""

from __future__ import annotations

import dataclasses
import functools
import importlib
import json

import pytest
import torch
from scripts import load_script
from test_analysis import TINY

from torchrl_cdc.analysis import rollout_run
from torchrl_cdc.analysis.message_probe import (
    CAPACITY_MODELS,
    PROBES,
    RankNetwork,
    fit_probe,
    message_probe,
    probe_data,
    rank_capacity,
    slot_scores,
)
from torchrl_cdc.envs import make_env, scenario_of
from torchrl_cdc.envs.line import line_targets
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
    start, end = scenario.landmark_pos[:, 0], scenario.landmark_pos[:, 1]
    torch.testing.assert_close(line_targets(start, end - start, 5), scenario.target_pos)


def test_probe_rows_pair_each_observation_with_its_message_target_and_rank(line_run):
    rollout, loaded = rollout_run(line_run, episodes=3, graph=False, messages=True)
    assert AGENTS.pairwise_message not in rollout.rollout.keys(True)  # never kept: (N, N, F)
    data = probe_data(rollout)
    rows = 3 * 50 * 4
    assert data["own_view"].shape == (rows, 6) and data["displacement"].shape == (rows, 2)
    assert data["message"].shape[0] == rows and data["late"].sum() == 3 * 10 * 4
    # The own view starts with the agent's position: adding the displacement lands on one of
    # the targets, a different one for each agent of a step.
    positions = data["own_view"][:, :2] + data["displacement"]
    targets = line_targets(
        rollout.landmarks[:, :50, 0], rollout.landmarks[:, :50, 1] - rollout.landmarks[:, :50, 0], 4
    )
    matched = torch.cdist(positions.view(-1, 4, 2), targets.reshape(-1, 4, 2)).min(-1)
    assert matched.values.max() < 1e-4
    assert (matched.indices.sort(-1).values == torch.arange(4)).all()
    # Its length is the matched distance the env recorded for those positions (after step t-1).
    recorded = rollout.rollout[("next", *AGENTS("info", "matched_distance"))][:, :-1]
    distance = data["displacement"].norm(dim=-1).view(3, 50, 4)[:, 1:]
    torch.testing.assert_close(distance, recorded.reshape(distance.shape), atol=1e-5, rtol=0)
    # Each row's message is the one the policy computes from that row's observation.
    with torch.no_grad():
        for step in (0, 17, 49):
            again = loaded.policy(rollout.rollout[:, step].exclude(AGENTS.message).clone())
            recorded_message = data["message"].view(3, 50, 4, -1)[:, step]
            torch.testing.assert_close(again[AGENTS.message], recorded_message)
    # Ranks: each step's agents hold 0, 1/3, 2/3 and 1 once each.
    ranks = data["rank"].view(-1, 4).sort(-1).values
    torch.testing.assert_close(ranks, torch.linspace(0, 1, 4).expand_as(ranks))


def test_the_probe_reads_what_its_inputs_hold():
    torch.manual_seed(0)
    signal, noise = torch.rand(3000, 1), torch.rand(3000, 1)
    target = torch.cat((signal, -signal), dim=-1) * 0.5
    train, test = slice(0, 2400), slice(2400, None)
    state = torch.random.get_rng_state()
    informed = fit_probe(signal[train], target[train], signal[test], steps=500, seed=0)
    assert torch.equal(torch.random.get_rng_state(), state)  # the caller's generator untouched
    blind = fit_probe(noise[train], target[train], noise[test], steps=500, seed=0)
    informed_error = (informed - target[test]).norm(dim=-1).mean()
    blind_error = (blind - target[test]).norm(dim=-1).mean()
    # Blind, it can only predict the mean (a mean distance of about 0.18 here).
    assert informed_error < 0.03 < 0.15 < blind_error


def test_message_probe_holds_out_whole_episodes_and_refuses_what_it_cannot_probe(line_run):
    rollout, _ = rollout_run(line_run, episodes=5, graph=False, messages=True)
    result = message_probe(rollout, steps=20)
    data = probe_data(rollout)
    for suffix, rows in (("", slice(None)), ("_late", data["late"])):
        # Predicting no move scores the mean matched distance and the share already at target.
        distance = data["displacement"].norm(dim=-1)[rows]
        assert result[f"error_none{suffix}"] == pytest.approx(float(distance.mean()))
        at_target = float((distance < 0.05).double().mean())
        assert result[f"within_success_none{suffix}"] == pytest.approx(at_target)
        for name in PROBES:
            assert 0 <= result[f"within_success_{name}{suffix}"] <= 1
            assert result[f"error_{name}{suffix}"] > 0
        assert result[f"gain_message{suffix}_std"] >= 0
    without, _ = rollout_run(line_run, episodes=5, graph=False)
    with pytest.raises(ValueError, match="without the messages"):
        message_probe(without)
    with pytest.raises(ValueError, match="not 'formation'"):
        message_probe(dataclasses.replace(rollout, scenario="formation"))
    with pytest.raises(ValueError, match="none ending early"):
        message_probe(dataclasses.replace(rollout, lengths=rollout.lengths - 1))
    with pytest.raises(ValueError, match="cannot make 6 folds"):
        message_probe(rollout, folds=6)


def test_each_fold_is_predicted_by_probes_fitted_on_the_other_episodes(line_run, monkeypatch):
    module = importlib.import_module("torchrl_cdc.analysis.message_probe")  # not the function

    rollout, _ = rollout_run(line_run, episodes=4, graph=False, messages=True)
    episode = probe_data(rollout)["episode"]
    seen = []
    real_fit = module.fit_probe

    def recording_fit(train_inputs, train_targets, test_inputs, **kwargs):
        seen.append((len(train_inputs), len(test_inputs)))
        return real_fit(train_inputs, train_targets, test_inputs, **kwargs)

    monkeypatch.setattr(module, "fit_probe", recording_fit)
    module.message_probe(rollout, steps=1, folds=2)
    per_episode = (episode == 0).sum().item()
    # Two folds of two whole episodes each, for each probe: train on one half, predict the other.
    assert seen == [(2 * per_episode, 2 * per_episode)] * (2 * len(PROBES))


def quick_script(monkeypatch):
    """The script, its probes fitted for a few steps: these tests check its rows, not fits."""
    script = load_script("benchmarks/message_probe.py")
    monkeypatch.setattr(script, "message_probe", functools.partial(message_probe, steps=5))
    return script


def test_message_probe_script(line_run, tmp_path, monkeypatch):
    script = quick_script(monkeypatch)
    out = tmp_path / "probe.json"
    (row,) = script.main([str(line_run), "--episodes", "5", "--out", str(out)])
    assert row["n_agents"] == 4 and row["run"] == "line"
    payload = json.loads(out.read_text())
    assert payload["runs"] == [row] and "message_probe.py" in payload["command"]
    assert "| `line` | 4 |" in out.with_suffix(".md").read_text()


def test_a_checkpoint_pattern_gives_a_row_per_kept_policy(line_run, tmp_path, capsys, monkeypatch):
    script = quick_script(monkeypatch)
    kept = sorted(path.name for path in (line_run / "checkpoints").glob("policy_*.pt"))
    assert kept  # the tiny run keeps its evaluation's policy
    out = tmp_path / "over_training.json"
    argv = [str(line_run), "--episodes", "5", "--checkpoint", "policy_*.pt", "--out", str(out)]
    rows = script.main(argv)
    frames = [row["frames"] for row in rows]
    assert frames == [int(name[7:-3]) for name in kept] and frames == sorted(frames)
    with pytest.raises(SystemExit):
        script.main([str(line_run), "--checkpoint", "nothing_*.pt", "--out", str(out)])
    assert "no checkpoint matches 'nothing_*.pt'" in capsys.readouterr().err


def test_slot_scores_count_slots_agents_and_whole_steps():
    rank = torch.tensor([[0.0, 1 / 3, 2 / 3, 1.0], [0.0, 1 / 3, 2 / 3, 1.0]])
    # Step 0: every agent within half a slot of its own; step 1: the last two swapped.
    predicted = torch.tensor([[0.1, 0.3, 0.7, 0.9], [0.0, 1 / 3, 1.0, 2 / 3]])
    scores = slot_scores(predicted, rank)
    step_errors = [0.1 + 1 / 30 + 1 / 30 + 0.1, 2 / 3]  # over the agents, in ranks (0 to 1)
    assert scores["slot_error"] == pytest.approx(3 * sum(step_errors) / 8)
    assert scores["right_slot"] == pytest.approx(6 / 8)
    assert scores["all_right"] == pytest.approx(1 / 2)


@pytest.mark.parametrize("name", list(CAPACITY_MODELS))
def test_rank_networks_read_the_team_as_a_set_and_only_directed_messages_tell_a_pair_apart(name):
    messages, sees_observation = CAPACITY_MODELS[name]
    torch.manual_seed(0)
    team = torch.randn(2, 5, 3)
    order = torch.tensor([3, 0, 4, 1, 2])
    network = RankNetwork(3, messages, sees_observation)
    with torch.no_grad():
        # Permuting the agents permutes their ranks: no agent has a fixed place.
        torch.testing.assert_close(network(team[:, order]), network(team)[:, order])
        moved = team.clone()
        moved[:, 1:] += 1.0
        changed = network(moved)[:, 0] != network(team)[:, 0]
    assert bool(changed.all()) == (messages is not None)  # own view: only o_0 counts
    # The head reads the message, and the own observation beside it where the name says so.
    message_width = 0 if messages is None else network.graph.message_dim
    assert network.head[0].in_features == message_width + (3 if sees_observation else 0)
    if messages is not None:
        pair = network.graph(team)[0]
        same = torch.allclose(pair[:, 0, 1], pair[:, 1, 0])
        assert same == (messages == "symmetric")


def test_rank_network_rejects_an_unknown_message_shape():
    with pytest.raises(ValueError, match="messages must be None, 'symmetric' or 'directed'"):
        RankNetwork(3, "undirected")


def test_rank_capacity_scores_each_network_on_held_out_episodes(line_run):
    rollout, _ = rollout_run(line_run, episodes=3, graph=False, messages=True)
    result = rank_capacity(rollout, steps=3, held_out=1, batch_size=8)
    assert list(result) == list(CAPACITY_MODELS)
    for scores in result.values():
        assert 0 <= scores["right_slot"] <= 1 and 0 <= scores["all_right"] <= 1
        assert scores["slot_error"] > 0 and scores["train_loss"] > 0
    with pytest.raises(ValueError, match="3 held-out episodes leave none of 3"):
        rank_capacity(rollout, held_out=3)
    with pytest.raises(ValueError, match="not 'formation'"):
        rank_capacity(dataclasses.replace(rollout, scenario="formation"), steps=1, held_out=1)


def test_rank_capacity_script(line_run, tmp_path, monkeypatch):
    script = load_script("benchmarks/rank_capacity.py")
    monkeypatch.setattr(script, "STEPS", 2)
    monkeypatch.setattr(script, "HELD_OUT", 1)
    out = tmp_path / "capacity.json"
    (row,) = script.main([str(line_run), "--episodes", "3", "--out", str(out)])
    assert row["run"] == "line" and row["steps"] == 2 and set(CAPACITY_MODELS) <= set(row)
    page = out.with_suffix(".md").read_text()
    assert "| `line` | 4 |" in page and "| directed |" in page and "| directed_own_view |" in page
