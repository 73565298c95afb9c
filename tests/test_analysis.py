"""Communication analysis, team-size transfer and the IPPO heat-kernel agent on tiny runs.

One tiny CDC run per task is trained once for the module; the scripts' outputs are checked for
existence, shapes and finite values (not for quality: the policies are barely trained).
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import sys
from pathlib import Path

import pytest
import torch
from PIL import Image
from scripts import load_script

from torchrl_cdc.algorithms import IPPOHeatKernelConfig, IPPOHeatKernelRecipe
from torchrl_cdc.analysis import (
    capture_message_weights,
    degree_centrality,
    eigenvector_centrality,
    rollout_run,
)
from torchrl_cdc.analysis.plots import frame_steps
from torchrl_cdc.envs import make_env
from torchrl_cdc.modules import HeatKernelAttention
from torchrl_cdc.training import cli, load_run, make_run_env
from torchrl_cdc.training.evaluation import evaluate_run

ROOT = Path(__file__).resolve().parents[1]
TINY = [
    "--preset",
    "tiny",
    "--frames",
    "600",
    "--eval-every",
    "600",
    "--warmup-frames",
    "300",
    "--eval-episodes",
    "2",
    "--final-eval-episodes",
    "2",
    "--logger",
    "none",
]


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("runs")
    paths = {}
    for scenario in ("formation", "pack"):
        paths[scenario] = root / scenario
        cli.main(["cdc"], "test", [*TINY, "--scenario", scenario, "--out", str(paths[scenario])])
    return paths


def assert_finite(values) -> None:
    assert torch.isfinite(torch.as_tensor(values, dtype=torch.float64)).all()


def test_rollout_records_graph_and_matches_evaluate(runs):
    rollout, loaded = rollout_run(runs["formation"], episodes=3)
    assert loaded.algorithm == "cdc"
    assert rollout.heat_kernel.shape == (3, 50, 4, 4)
    assert rollout.positions.shape == (3, 51, 4, 2)
    assert rollout.landmarks.shape == (3, 51, 1, 2)
    assert rollout.lengths.tolist() == [50, 50, 50]
    heat = rollout.heat_kernel
    assert_finite(heat)
    assert (heat >= 0).all() and (heat <= 1 + 1e-6).all()
    torch.testing.assert_close(heat, heat.mT)
    # Same envs, seed and greedy policy as evaluate_run: the same metrics.
    reference = evaluate_run(runs["formation"], episodes=3)["metrics"]
    for name, stats in reference.items():
        assert rollout.metrics[name].mean().item() == pytest.approx(stats["mean"], abs=1e-5)
    # The first recorded positions are those the observation of step 0 shows.
    observation = rollout.rollout.get(("agents", "observation"))[:, 0, :, 2:4]
    torch.testing.assert_close(rollout.positions[:, 0], observation)


def test_the_analysis_package_works_without_matplotlib(runs, tmp_path):
    # matplotlib is the plot extra: only drawing needs it, and drawing says so before any work.
    import subprocess
    import sys

    script = f"""
import sys
sys.modules["matplotlib"] = None  # what a base install without the plot extra sees
from torchrl_cdc.analysis import analyse_communication, team_size_transfer, shortfall
try:
    analyse_communication({str(runs["formation"])!r}, {str(tmp_path / "drawn")!r})
except ModuleNotFoundError as error:
    print(error)
"""
    result = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 0, result.stderr
    assert "pip install 'torchrl-cdc[plot]'" in result.stdout
    assert not (tmp_path / "drawn").exists()


def test_capture_needs_a_communication_layer():
    with pytest.raises(ValueError, match="MessageWeighting"):
        with capture_message_weights(torch.nn.Linear(2, 2)):
            pass


def test_centrality_matches_networkx():
    nx = pytest.importorskip("networkx")
    generator = torch.Generator().manual_seed(0)
    weights = torch.rand(6, 6, generator=generator, dtype=torch.float64)
    weights = weights + weights.mT
    graph = nx.Graph()
    for u in range(6):
        for v in range(u + 1, 6):
            graph.add_edge(u, v, weight=float(weights[u, v]))
    degrees = dict(graph.degree(weight="weight"))
    expected = nx.eigenvector_centrality_numpy(graph, weight="weight")
    torch.testing.assert_close(
        degree_centrality(weights), torch.tensor([degrees[i] for i in range(6)]).double()
    )
    torch.testing.assert_close(
        eigenvector_centrality(weights), torch.tensor([expected[i] for i in range(6)]).double()
    )
    # No edges at all: every agent is equally central.
    torch.testing.assert_close(eigenvector_centrality(torch.eye(3)), torch.full((3,), 3**-0.5))


def test_centrality_of_an_ablations_weights_counts_what_the_others_take():
    nx = pytest.importorskip("networkx")
    generator = torch.Generator().manual_seed(1)
    # Row-stochastic, as softmax, k-NN and the mean give: every row degree is the same.
    weights = torch.softmax(torch.randn(5, 5, generator=generator, dtype=torch.float64), -1)
    graph = nx.DiGraph()
    for u in range(5):
        for v in range(5):
            if u != v:
                graph.add_edge(u, v, weight=float(weights[u, v]))
    in_degrees = dict(graph.in_degree(weight="weight"))
    expected = nx.eigenvector_centrality_numpy(graph, weight="weight")
    torch.testing.assert_close(
        degree_centrality(weights), torch.tensor([in_degrees[i] for i in range(5)]).double()
    )
    torch.testing.assert_close(
        eigenvector_centrality(weights), torch.tensor([expected[i] for i in range(5)]).double()
    )


def test_frame_steps():
    assert frame_steps(50, 5) == [0, 12, 24, 37, 49]
    assert frame_steps(3, 5) == [0, 1, 2]
    assert frame_steps(4, 0) == [0, 1, 2, 3]


def test_analyse_communication_outputs(runs, tmp_path, capsys):
    script = load_script("examples/analyse_communication.py")
    out = tmp_path / "analysis"
    argv = [str(runs["formation"]), "--episodes", "3", "--max-steps", "8", "--frames", "3"]
    script.main([*argv, "--out", str(out)])
    frames = sorted((out / "frames").glob("frame_*.png"))
    assert [p.name for p in frames] == ["frame_001.png", "frame_005.png", "frame_008.png"]
    for name in ("frames_strip.png", "heatmap.png", "circular_graph.png", *frames):
        with Image.open(out / name) as image:
            assert image.size[0] > 100 and image.size[1] > 100
    with Image.open(out / "episode_0.gif") as gif:
        assert gif.n_frames == 8

    degrees = json.loads((out / "degree_centrality.json").read_text())
    assert degrees["scenario"] == "formation" and degrees["episodes"] == 3
    for step in ("first_step", "last_step"):
        stats = degrees[step]
        assert_finite([stats["mean"], stats["std"], stats["within_episode_std"]])
        assert torch.tensor(stats["per_episode"]).shape == (3, 4)
        assert stats["std"] >= 0
    table = (out / "degree_centrality.md").read_text()
    assert "| Environment | Beginning of episode | End of episode |" in table
    assert "Formation Control N = 4" in table

    graph = json.loads((out / "graph.json").read_text())
    mean_heat = torch.tensor(graph["mean_heat_kernel"])
    assert mean_heat.shape == (4, 4)
    assert_finite(mean_heat)
    centrality = torch.tensor(graph["eigenvector_centrality"])
    assert centrality.shape == (4,) and (centrality >= 0).all()
    assert torch.linalg.vector_norm(centrality).item() == pytest.approx(1.0, abs=1e-5)
    assert torch.tensor(graph["eigenvector_centrality_per_episode"]).shape == (3, 4)
    assert graph["episode_lengths"] == [8, 8, 8]

    # Drawn again with fewer frames: only this drawing's frames remain.
    from torchrl_cdc.analysis.plots import frame_steps

    script.main([*argv[:-1], "2", "--out", str(out)])
    expected = [f"frame_{step + 1:03d}.png" for step in frame_steps(8, 2)]
    assert sorted(p.name for p in (out / "frames").glob("frame_*.png")) == expected

    # Another run or checkpoint is not drawn over this analysis.
    drawn = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    for other in ([str(runs["pack"]), *argv[1:]], [*argv, "--checkpoint", "last.pt"]):
        with pytest.raises(SystemExit):
            script.main([*other, "--out", str(out)])
        assert "holds the analysis of" in capsys.readouterr().err
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == drawn


def test_analyse_communication_refuses_bad_settings_before_writing(runs, tmp_path, capsys):
    script = load_script("examples/analyse_communication.py")
    (tmp_path / "a_file").write_text("")
    (tmp_path / "mine" / "frames").mkdir(parents=True)
    (tmp_path / "mine" / "frames" / "frame_001.png").write_text("the user's own")
    for argv, says in (
        ([str(tmp_path / "typo")], "no config.json"),
        ([str(runs["formation"]), "--out", str(tmp_path / "mine")], "no earlier analysis"),
        ([str(runs["formation"]), "--out", str(tmp_path / "a_file")], "is a file, not a folder"),
        ([str(runs["formation"]), "--fps", "0"], "fps must be positive"),
        ([str(runs["formation"]), "--frames", "-3"], "n_frames must be >= 0"),
    ):
        with pytest.raises(SystemExit):
            script.main([*argv, "--episodes", "2", "--max-steps", "3"])
        assert says in capsys.readouterr().err
    with pytest.raises(SystemExit):
        script.main([str(runs["formation"]), "--episodes", "0", "--max-steps", "3"])
    assert "episodes must be a positive int, got 0" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file", "mine"]
    assert (tmp_path / "mine" / "frames" / "frame_001.png").read_text() == "the user's own"
    assert not (runs["formation"] / "analysis").exists()


def test_analyse_pack_marks_leaders(runs, tmp_path):
    script = load_script("examples/analyse_communication.py")
    out = tmp_path / "pack"
    script.main(
        [str(runs["pack"]), "--episodes", "2", "--max-steps", "3", "--no-gif", "--out", str(out)]
    )
    graph = json.loads((out / "graph.json").read_text())
    assert graph["leaders"] == [0, 1] and graph["scenario"] == "pack"
    assert len(list((out / "frames").glob("*.png"))) == 3
    assert not (out / "episode_0.gif").exists()
    assert graph["complete"] is True
    # A redraw of another episode leaves no GIF of the one drawn before beside its graph.json;
    # a GIF this tool did not draw there (evaluate.py --gif, say) stays.
    common = [str(runs["pack"]), "--episodes", "2", "--max-steps", "3", "--out", str(out)]
    script.main([*common, "--episode", "1"])
    assert (out / "episode_1.gif").is_file()
    (out / "episode_5.gif").write_bytes(b"GIF89a")
    script.main([*common, "--no-gif"])
    assert sorted(p.name for p in out.glob("episode_*.gif")) == ["episode_5.gif"]
    # An analysis stopped midway (after its first file) leaves a folder it redraws.
    graph = json.loads((out / "graph.json").read_text())
    started = ("run", "algorithm", "checkpoint", "n_agents", "drawn_episode")
    (out / "graph.json").write_text(
        json.dumps({**{k: graph[k] for k in started}, "complete": False})
    )
    (out / "heatmap.png").unlink()
    script.main([*common, "--no-gif"])
    assert json.loads((out / "graph.json").read_text())["complete"] is True


def test_team_size_transfer_script(runs, tmp_path, monkeypatch):
    script = load_script("benchmarks/team_size_transfer.py")
    # As if the runs were inside the checkout: the result names them relative to it.
    monkeypatch.setattr(sys.modules["common"], "ROOT", runs["formation"].parent)
    out = tmp_path / "transfer.json"
    argv = [str(runs["formation"]), str(runs["pack"]), "--team-sizes", "3", "5"]
    script.main([*argv, "--episodes", "3", "--out", str(out)])
    payload = json.loads(out.read_text())
    assert payload["code_version"]["commit"] and "team_size_transfer.py" in payload["command"]
    assert payload["command"].startswith("python benchmarks/team_size_transfer.py formation pack")
    assert [report["run"] for report in payload["runs"]] == ["formation", "pack"]
    formation, pack = payload["runs"]
    assert (formation["scenario"], pack["scenario"]) == ("formation", "pack")
    for report in (formation, pack):
        assert report["trained_n_agents"] == 4 and report["run"]
        assert [row["n_agents"] for row in report["results"]] == [3, 5]
        for row in report["results"]:
            for stats in row["metrics"].values():
                assert_finite([stats["mean"], stats["std"]])
    assert set(formation["results"][0]["metrics"]) >= {
        "farthest_distance",
        "farthest_target_distance",
        "success",
        "reward",
    }
    for row in pack["results"]:
        metrics = row["metrics"]
        assert metrics["farthest_distance"] == metrics["distance"]
        assert 0 < metrics["farthest_distance"]["mean"] < 2 * math.sqrt(2) + 0.5
    # Pack's table leads with the paper's farthest distance; Formation's with the target
    # distance (0 is perfect), not the nearest-landmark one (0.5 is perfect there).
    table = out.with_suffix(".md").read_text()
    assert "| # agents | farthest_distance | targets_caught |" in table
    assert "| # agents | farthest_target_distance | success |" in table
    headers = [line for line in table.splitlines() if line.startswith("| # agents")]
    assert ["farthest_distance |" in header for header in headers] == [False, True]


def test_team_size_transfer_script_takes_any_kept_checkpoint(runs, tmp_path, capsys):
    """An evaluation's policy file, as the loader accepts; a missing one is a usage error."""
    script = load_script("benchmarks/team_size_transfer.py")
    kept = sorted((runs["formation"] / "checkpoints").glob("policy_*.pt"))[-1].name
    out = tmp_path / "transfer.json"
    argv = [str(runs["formation"]), "--team-sizes", "3", "--episodes", "2", "--out", str(out)]
    script.main([*argv, "--checkpoint", kept])
    assert [report["checkpoint"] for report in json.loads(out.read_text())["runs"]] == [kept]
    capsys.readouterr()
    with pytest.raises(SystemExit):
        script.main([*argv, "--checkpoint", "policy_0000000001.pt"])
    assert "policy_0000000001.pt" in capsys.readouterr().err


@pytest.mark.parametrize("continuous", [True, False])
def test_ippo_heat_kernel_recipe_learns_a_step(continuous):
    env = make_env("formation", 3, 2, seed=0, continuous_actions=continuous)
    recipe = IPPOHeatKernelRecipe(env, IPPOHeatKernelConfig(epochs=1, minibatch_size=6))
    assert any(isinstance(m, HeatKernelAttention) for m in recipe.policy.modules())
    with torch.no_grad():
        batch = env.rollout(4, policy=recipe.collector_policy)
    assert ("agents", "pairwise_message") not in batch.keys(include_nested=True)
    info = recipe.learn(batch)
    assert_finite(list(info.values()))
    assert recipe.updates_done == 1


def test_ippo_heat_kernel_example_trains(capsys):
    script = load_script("examples/ippo_heat_kernel.py")
    history = script.main(["--frames", "400", "--num-envs", "4"])
    assert len(history) == 2 and all(row["frames"] == 200 for row in history)
    assert_finite([value for row in history for value in (row["reward"], row["loss"])])
    assert "mean team reward" in capsys.readouterr().out


def test_ippo_heat_kernel_example_policy_communicates():
    script = load_script("examples/ippo_heat_kernel.py")
    env = make_env("formation", 3, 2, seed=0)
    policy = script.heat_kernel_policy(env)
    assert any(isinstance(m, HeatKernelAttention) for m in policy.modules())
    with torch.no_grad():
        batch = env.rollout(2, policy=policy)
    assert batch["agents", "action"].shape == (2, 2, 3, 2)
    assert ("agents", "pairwise_message") not in batch.keys(include_nested=True)
    # Another agent's observation reaches an agent's action distribution (through H).
    td = env.reset()
    moved = td.clone()
    moved["agents", "observation"][:, 2] += 1.0
    with torch.no_grad():
        before, after = policy(td.clone()), policy(moved)
    assert not torch.allclose(before["agents", "loc"][:, :2], after["agents", "loc"][:, :2])


def test_docs_reuse_example_runs():
    text = (ROOT / "docs" / "analysis.md").read_text()
    blocks = [b for b in re.findall(r"```python\n(.*?)```", text, flags=re.S) if "IPPOLoss" in b]
    assert len(blocks) == 1
    namespace: dict = {}
    exec(compile(blocks[0], "docs/analysis.md", "exec"), namespace)
    assert torch.isfinite(namespace["losses"]["loss_objective"])
    assert namespace["batch"].get(("agents", "action")).shape == (16, 10, 4, 2)


def test_shortfall_script_splits_the_matched_distance(runs, tmp_path, capsys):
    script = load_script("benchmarks/shortfall.py")
    out = tmp_path / "shortfall.json"
    (row,) = script.main([str(runs["formation"]), "--episodes", "3", "--out", str(out)])
    # Every matched target lies on the curve, so the curve is never farther than the target.
    assert 0 <= row["shape_distance"] <= row["matched_distance"]
    assert 0 <= row["spacing_share"] <= 1
    assert row["agents_at_target"] <= row["agents_on_shape"]
    assert row["late_motion"] >= 0 and 0 <= row["late_target_changes"] <= 1
    payload = json.loads(out.read_text())
    assert payload["runs"] == [row] and "shortfall.py" in payload["command"]
    assert "| run | frames | success_at_end |" in out.with_suffix(".md").read_text()
    capsys.readouterr()
    with pytest.raises(SystemExit):
        script.main([str(runs["pack"]), "--episodes", "2", "--out", str(tmp_path / "p.json")])
    assert "a pack run; shortfall covers ('formation', 'line')" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("script_name", "offers_pattern"),
    [("shortfall.py", True), ("message_probe.py", True), ("rest_probe.py", False)],
)
def test_report_scripts_help_offers_only_the_checkpoints_they_take(
    capsys, script_name, offers_pattern
):
    """rest_probe needs the critic, so its help does not offer the policy-only files."""
    script = load_script(f"benchmarks/{script_name}")
    with pytest.raises(SystemExit):
        script.main(["--help"])
    offered = " ".join(capsys.readouterr().out.split())
    assert ("'policy_*.pt': every policy" in offered) is offers_pattern
    assert ("policy_<frames>.pt is refused" in offered) is not offers_pattern


@pytest.mark.parametrize("script_name", ["shortfall.py", "rest_probe.py", "team_size_transfer.py"])
def test_report_scripts_refuse_a_markdown_out_and_a_missing_run(
    runs, tmp_path, capsys, script_name
):
    """``--out X.md`` would write the JSON and then the Markdown page over it."""
    script = load_script(f"benchmarks/{script_name}")
    with pytest.raises(SystemExit):
        script.main([str(runs["formation"]), "--out", str(tmp_path / "page.md")])
    assert "must name a .json file" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        script.main([str(tmp_path / "typo"), "--out", str(tmp_path / "r.json")])
    assert "typo" in capsys.readouterr().err
    # Late in the list too: refused before the first run is measured.
    with pytest.raises(SystemExit):
        script.main(
            [str(runs["formation"]), str(tmp_path / "typo"), "--out", str(tmp_path / "r.json")]
        )
    printed = capsys.readouterr()
    assert "typo has no config.json" in printed.err and printed.out == ""
    assert not list(tmp_path.iterdir())
    # A page of the user's that no result of this name wrote is not replaced.
    notes = tmp_path / "notes.md"
    notes.write_text("mine")
    with pytest.raises(SystemExit):
        script.main([str(runs["formation"]), "--out", str(tmp_path / "notes.json")])
    assert "is not the page of a result notes.json" in capsys.readouterr().err
    assert notes.read_text() == "mine" and not (tmp_path / "notes.json").exists()


def _rollout_of(positions: torch.Tensor, matched_target: torch.Tensor, lengths: torch.Tensor):
    from tensordict import TensorDict

    from torchrl_cdc.analysis.rollout import CommunicationRollout

    episodes, steps, n_agents = matched_target.shape
    info = TensorDict({"matched_target": matched_target.unsqueeze(-1).float()}, [episodes, steps])
    td = TensorDict({"next": {"agents": {"info": info}}}, [episodes, steps])
    return CommunicationRollout(
        scenario="line",
        heat_kernel=torch.eye(n_agents).expand(episodes, steps, n_agents, n_agents),
        positions=positions,
        landmarks=torch.zeros(episodes, steps + 1, 2, 2),
        lengths=lengths,
        leaders=(),
        metrics={},
        rollout=td,
    )


def test_at_last_step_reads_each_episodes_own_last_step():
    steps, n_agents = 5, 2
    values = torch.arange(2 * steps).view(2, steps, 1).expand(2, steps, n_agents)
    lengths = torch.tensor([steps, 2])  # the second episode terminated after 2 steps
    rollout = _rollout_of(torch.zeros(2, steps + 1, n_agents, 2), values, lengths)
    assert rollout.at_last_step(values).tolist() == [[4, 4], [6, 6]]


def test_settling_tells_a_team_at_rest_from_one_that_circulates():
    from torchrl_cdc.analysis.shortfall import settling

    steps, n_agents = 20, 3
    at_rest = torch.zeros(1, steps + 1, n_agents, 2)
    fixed_targets = torch.arange(n_agents).expand(1, steps, n_agents)
    rest = settling(_rollout_of(at_rest, fixed_targets, torch.tensor([steps])))
    assert rest == {"late_motion": 0.0, "late_target_changes": 0.0}

    # Every agent moves 0.1 a step and the slots rotate each step (a conveyor belt).
    moving = torch.zeros(1, steps + 1, n_agents, 2)
    moving[..., 0] = 0.1 * torch.arange(steps + 1).view(1, -1, 1)
    rotating = (torch.arange(n_agents) + torch.arange(steps).view(-1, 1)) % n_agents
    circulating = settling(_rollout_of(moving, rotating.unsqueeze(0), torch.tensor([steps])))
    assert circulating["late_motion"] == pytest.approx(0.1)
    assert circulating["late_target_changes"] == 1.0

    # Only an episode's own last steps count: this one ended (terminated) at rest by step 8,
    # and then the env kept moving and relabelling.
    ended_early = moving.clone()
    ended_early[:, :9] = moving[:, 9:10]  # at rest until step 9, then moving again
    targets = rotating.clone()
    targets[:8] = 0
    early = settling(_rollout_of(ended_early, targets.unsqueeze(0), torch.tensor([8])), steps=5)
    assert early == {"late_motion": 0.0, "late_target_changes": 0.0}


def test_rest_probe_starts_at_the_optimum(runs, tmp_path, capsys):
    from torchrl_cdc.analysis.rest import place_on_targets, rest_action
    from torchrl_cdc.envs import scenario_of

    env = make_env("line", n_agents=3, num_envs=4, seed=0)
    place_on_targets(env)
    state = scenario_of(env).compute_step_state()
    assert state["info"]["matched_distance"].max() < 1e-6 and bool(state["success"].all())
    assert not rest_action(env).any()
    discrete = make_env("formation", n_agents=3, num_envs=2, seed=0, continuous_actions=False)
    assert (rest_action(discrete).argmax(-1) == 0).all()

    # |dQ/da_j| is one agent's slope of the team value, against central differences.
    from torchrl_cdc.analysis.rest import _state_action_value, value_and_action_slope

    probe_env = make_run_env(runs["formation"], 2, seed=0)
    loaded = load_run(runs["formation"], probe_env, with_recipe=True)
    observation, action = place_on_targets(probe_env), rest_action(probe_env)
    _, slope = value_and_action_slope(loaded.recipe, observation, action)
    step, gradient = 1e-3, torch.zeros_like(action)
    for index in range(action.shape[-1]):
        shift = torch.zeros_like(action)
        shift[:, 1, index] = step
        with torch.no_grad():
            up, down = (
                _state_action_value(loaded.recipe, observation, action + sign * shift)[:, 0, 0]
                for sign in (1, -1)
            )
        gradient[:, 1, index] = (up - down) / (2 * step)
    torch.testing.assert_close(slope[:, 1], gradient[:, 1].norm(dim=-1), rtol=0.02, atol=1e-4)

    script = load_script("benchmarks/rest_probe.py")
    out = tmp_path / "rest.json"
    (row,) = script.main([str(runs["formation"]), "--episodes", "3", "--out", str(out)])
    assert row["scenario"] == "formation" and 0 <= row["critic_prefers_rest"] <= 1
    assert_finite([row["actor_push"], row["q_actor"], row["q_rest"], row["critic_slope_at_rest"]])
    assert sorted(row["drift"]) == [1, 5, 10, 25, 49]
    assert row["speed_at_end"] >= 0
    assert json.loads(out.read_text())["runs"][0]["run"] == row["run"]
    # A run with a longer horizon drifts to a later last step: both fit one table.
    longer = {**row, "run": "longer", "drift": {**row["drift"], 99: row["drift"][49]}}
    lines = script.table([row, longer]).splitlines()
    assert "after 49 | distance / success after 99 |" in lines[0]
    assert lines[2].count("–") == 1 and "–" not in lines[3]
    capsys.readouterr()
    with pytest.raises(SystemExit):
        script.main([str(runs["pack"]), "--episodes", "2", "--out", str(tmp_path / "p.json")])
    assert "got 'pack'" in capsys.readouterr().err


def test_team_size_transfer_defaults_follow_the_trained_size(runs, tmp_path, monkeypatch):
    from torchrl_cdc.analysis import transfer

    class FirstSize(Exception):
        """Stops the transfer at its first rollout, whose team size is all this test needs."""

    def first_rollout(run_dir, *, episodes, n_agents, checkpoint, seed, graph):
        raise FirstSize(n_agents)

    monkeypatch.setattr(transfer, "rollout_run", first_rollout)
    with pytest.raises(FirstSize) as first:
        transfer.team_size_transfer(runs["formation"])
    assert first.value.args == (3,)  # a 4-agent run starts at the paper's 3
    config = runs["formation"] / "config.json"
    saved = json.loads(config.read_text())
    saved["train"]["n_agents"] = 7
    moved = tmp_path / "seven"
    moved.mkdir()
    (moved / "config.json").write_text(json.dumps(saved))
    with pytest.raises(ValueError, match="trained with 7 agents, which has no default"):
        transfer.team_size_transfer(moved)


def test_frames_of_a_rollout_without_the_graph_draw_the_agents_alone(tmp_path):
    import dataclasses

    from torchrl_cdc.analysis.plots import save_frame_strip, save_frames, save_gif

    steps, n_agents = 4, 3
    positions = torch.rand(1, steps + 1, n_agents, 2)
    targets = torch.zeros(1, steps, n_agents, dtype=torch.long)
    rollout = dataclasses.replace(
        _rollout_of(positions, targets, torch.tensor([steps])), heat_kernel=None
    )
    frames = save_frames(rollout, 0, tmp_path / "frames", [0, 3])
    assert [p.name for p in frames] == ["frame_001.png", "frame_004.png"]
    assert save_frame_strip(rollout, 0, tmp_path / "strip.png", [0, 3]).stat().st_size > 0
    assert save_gif(rollout, 0, tmp_path / "episode.gif").stat().st_size > 0


def test_collision_timing_counts_the_tasks_pairs_per_stretch():
    from torchrl_cdc.analysis.collisions import collision_timing

    steps, n_agents = 6, 3
    positions = torch.zeros(2, steps + 1, n_agents, 2)
    positions[..., 0] = torch.tensor([0.0, 1.0, 2.0])  # apart: 1.0 > 2 * 0.15
    # Episode 0: agents 0 and 1 touch after steps 0 and 5 (position indices 1 and 6);
    # episode 1 (it ends after 4 steps): all three touch after step 1, and after step 4, past
    # its end, which does not count.
    positions[0, 1, 1, 0] = positions[0, 6, 1, 0] = 0.2
    positions[1, 2] = 0.0
    positions[1, 5] = 0.0
    rollout = dataclasses.replace(
        _rollout_of(positions, torch.zeros(2, steps, n_agents), torch.tensor([steps, 4])),
        scenario="navigation",
        landmarks=torch.zeros(2, steps + 1, n_agents, 2),
    )
    timing = collision_timing(rollout)
    assert timing["collisions"] == pytest.approx((2 + 3) / 2)
    # Agent 1 of episode 0 moves 0.8 in steps 1, 2 and 6; in episode 1 the three gather at 0
    # after step 2 (they move 0, 1 and 2) and go back in step 3; its steps 5 and 6 do not count.
    assert timing["stretches"] == [
        {
            "steps": "1-2",
            "collisions": pytest.approx((1 + 3) / 2),
            "motion": pytest.approx((0.8 / 3 + 0.8 / 3 + 0 + 1) / 4),
        },
        {"steps": "3-4", "collisions": 0.0, "motion": pytest.approx((0 + 0 + 1 + 0) / 4)},
        {"steps": "5-6", "collisions": pytest.approx(1 / 2), "motion": pytest.approx(0.4 / 3)},
    ]
    assert timing["path_length"] == pytest.approx((0.8 + 2) / 2)
    with pytest.raises(ValueError, match="a line run; collision timing covers navigation"):
        collision_timing(dataclasses.replace(rollout, scenario="line"))


def test_collision_timing_script_matches_the_metric_of_a_shipped_navigation_run(tmp_path):
    from torchrl_cdc.analysis.collisions import collision_timing
    from torchrl_cdc.analysis.rollout import rollout_run

    run = ROOT / "benchmarks/results/runs/cdc_navigation_N10_s0"
    rollout, _ = rollout_run(run, episodes=3, graph=False)
    timing = collision_timing(rollout)
    assert timing["collisions"] == pytest.approx(float(rollout.metrics["collisions"].mean()))
    assert timing["collisions"] > 0
    assert sum(stretch["collisions"] for stretch in timing["stretches"]) == pytest.approx(
        timing["collisions"]
    )
    script = load_script("benchmarks/collision_timing.py")
    out = tmp_path / "timing.json"
    [row] = script.main([str(run), "--episodes", "3", "--out", str(out)])
    assert row["collisions"] == pytest.approx(timing["collisions"])
    assert row["coverage"] == pytest.approx(row["reward"] + row["collisions"])
    page = out.with_suffix(".md").read_text()
    assert "| run | N | frames | reward | coverage | collisions | steps 1-8 |" in page
    assert "| path length | motion 1-8 | motion 9-17 | motion 18-25 |" in page

    def steps_in(stretch: dict) -> int:  # "9-17" holds 9 steps; these episodes run to the end
        first, last = map(int, stretch["steps"].split("-"))
        return last - first + 1

    assert row["path_length"] == pytest.approx(
        sum(stretch["motion"] * steps_in(stretch) for stretch in row["stretches"])
    )


def _ranked_rollout():
    """Three agents on a line at x = 0, 1, 3 (so each one's others, nearest first, are known),
    two steps; the second episode ends after one, and its step past the end would change
    every number if it counted."""
    from tensordict import TensorDict

    from torchrl_cdc.analysis.rollout import CommunicationRollout

    heat = torch.tensor([[0.4, 0.45, 0.15], [0.45, 0.1, 0.45], [0.15, 0.45, 0.4]])
    heat = heat.expand(2, 2, 3, 3).clone()
    positions = torch.zeros(2, 3, 3, 2)
    positions[..., 0] = torch.tensor([0.0, 1.0, 3.0])
    positions[1, 1, :, 0] = torch.tensor([5.0, 0.0, 0.1])
    heat[1, 1] = torch.tensor([[0.0, 0.9, 0.1], [0.9, 0.0, 0.1], [0.1, 0.9, 0.0]])
    strength = heat * (1 - torch.eye(3))
    td = TensorDict({"agents": {"connectivity": strength}}, [2, 2])
    return CommunicationRollout(
        scenario="formation",
        heat_kernel=heat,
        positions=positions,
        landmarks=torch.zeros(2, 3, 3, 2),
        lengths=torch.tensor([2, 1]),
        leaders=(),
        metrics={},
        rollout=td,
    )


def test_weight_by_distance_ranks_each_agents_others_nearest_first():
    from torchrl_cdc.analysis.proximity import weight_by_distance

    by_distance = weight_by_distance(_ranked_rollout())
    assert by_distance["steps"] == 3
    assert by_distance["self_weight"] == pytest.approx(0.3)
    assert by_distance["uniform_share"] == 0.5
    # Agent 0 puts 0.45 of its 0.6 off itself on agent 1 (nearest), agent 1 splits evenly,
    # agent 2 puts 0.45 of 0.6 on agent 1 (nearest): (0.75 + 0.5 + 0.75) / 3.
    assert by_distance["share_by_rank"] == pytest.approx([2 / 3, 1 / 3])
    assert by_distance["strength_by_rank"] == pytest.approx([0.45, (0.15 + 0.45 + 0.15) / 3])
    # Pairs (0,1), (0,2), (1,2): H 0.45, 0.15, 0.45 against distances 1, 3, 2.
    assert by_distance["corr_H_with_distance"] == pytest.approx(-0.3 / math.sqrt(0.06 * 2))
    assert by_distance["nearest_distance"] == pytest.approx(4 / 3)
    assert by_distance["farthest_distance"] == pytest.approx(8 / 3)


def test_weight_by_distance_refuses_what_it_cannot_rank():
    from torchrl_cdc.analysis.proximity import weight_by_distance

    rollout = _ranked_rollout()
    with pytest.raises(ValueError, match="without the communication graph"):
        weight_by_distance(dataclasses.replace(rollout, heat_kernel=None))
    two = dataclasses.replace(
        rollout,
        heat_kernel=rollout.heat_kernel[..., :2, :2],
        positions=rollout.positions[:, :, :2],
    )
    with pytest.raises(ValueError, match="3 agents or more, got 2"):
        weight_by_distance(two)


def test_weights_by_distance_script_tables_a_shipped_policy(tmp_path):
    from torchrl_cdc.analysis.proximity import weight_by_distance
    from torchrl_cdc.analysis.rollout import rollout_run

    run = ROOT / "torchrl_cdc/pretrained/formation_N4"
    script = load_script("benchmarks/weights_by_distance.py")
    out = tmp_path / "by_distance.json"
    [row] = script.main([str(run), "--episodes", "2", "--out", str(out)])
    rollout, _ = rollout_run(run, episodes=2)
    assert row["share_by_rank"] == pytest.approx(weight_by_distance(rollout)["share_by_rank"])
    assert row["steps"] == 100 and len(row["share_by_rank"]) == 3
    assert sum(row["share_by_rank"]) == pytest.approx(1)
    page = out.with_suffix(".md").read_text()
    assert "| `formation_N4` | 4 | formation |" in page
    assert " ".join(f"{share:.3f}" for share in row["share_by_rank"]) in page


def test_weight_statistics_on_hand_made_weights():
    from torchrl_cdc.analysis.connectivity import weight_statistics

    strength = torch.tensor([[[0.0, 1.0, 0.0], [1.0, 0.0, 0.5], [0.0, 0.5, 0.0]]])
    heat = torch.eye(3).unsqueeze(0) * 0.5 + strength * 0.2  # H_uv = 0.2 S_uv off the diagonal
    stats = weight_statistics(strength, heat)
    assert stats["self_weight_mean"] == pytest.approx(0.5)
    assert stats["off_diagonal_max"] == pytest.approx(0.2)
    assert stats["corr_H_with_S"] == pytest.approx(1.0)
    off_total = 0.2 * strength.sum()
    assert stats["weight_on_others"] == pytest.approx(float(off_total / (off_total + 1.5)))


def test_connectivity_statistics_count_only_the_steps_before_each_end():
    from torchrl_cdc.analysis.connectivity import connectivity_statistics

    rollout = _ranked_rollout()
    stats = connectivity_statistics(rollout)
    assert stats["steps"] == 3
    # Off the diagonal, the three counted steps share s_uv 0.45, 0.15, 0.45 per agent pair
    # (the step past the second episode's end, with 0.9 and 0.1, would change every number).
    assert stats["strength_mean"] == pytest.approx((0.45 * 4 + 0.15 * 2) / 6)
    assert stats["strength_below_0.01"] == 0 and stats["strength_above_0.99"] == 0
    assert stats["self_weight_mean"] == pytest.approx(0.3)
    assert stats["off_diagonal_max"] == pytest.approx(0.45)
    assert stats["corr_H_with_S"] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="without the communication graph"):
        connectivity_statistics(dataclasses.replace(rollout, heat_kernel=None))


def test_connectivity_script_writes_the_statistics_of_a_shipped_policy(tmp_path, capsys):
    from torchrl_cdc.analysis.connectivity import connectivity_statistics
    from torchrl_cdc.analysis.rollout import rollout_run

    run = ROOT / "torchrl_cdc/pretrained/formation_N4"
    script = load_script("benchmarks/connectivity_stats.py")
    out = tmp_path / "connectivity.json"
    stats = script.main([str(run), "--episodes", "2", "--out", str(out)])
    rollout, _ = rollout_run(run, episodes=2)
    assert stats == pytest.approx(connectivity_statistics(rollout))
    written = json.loads(out.read_text())
    assert written["command"] == (
        f"python benchmarks/connectivity_stats.py torchrl_cdc/pretrained/formation_N4 "
        f"--episodes 2 --out {out}"
    )
    assert written["run"] == "torchrl_cdc/pretrained/formation_N4"
    assert written["stats"] == pytest.approx(stats) and stats["steps"] == 100
    with pytest.raises(SystemExit):
        script.main([str(tmp_path), "--out", str(out)])
    assert "config.json" in capsys.readouterr().err
