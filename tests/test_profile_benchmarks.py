"""benchmarks/profile_update.py --run and benchmarks/heat_kernel.py --graphs-from on a tiny run."""

from __future__ import annotations

import pytest
import torch
from scripts import load_script

from torchrl_cdc.envs import make_env
from torchrl_cdc.training import cli, load_run, make_run_env
from torchrl_cdc.training.checkpoint import load_checkpoint


def latest_reference_index(strength: torch.Tensor, **settings) -> dict[str, float]:
    """Quantiles over graphs of each graph's latest stable-time index, from the reference."""
    from heat_kernel_reference import reference_stable_heat_kernel

    _, index, _ = reference_stable_heat_kernel(strength.double(), **settings, return_index=True)
    latest = index.flatten(1).amax(1).double()
    assert (latest >= 0).all()  # every graph has a stable pair
    levels = torch.tensor([0.5, 0.9, 0.99, 1.0], dtype=torch.float64)
    return dict(zip(("median", "p90", "p99", "max"), torch.quantile(latest, levels).tolist()))


def test_a_trained_run_is_profiled_with_its_own_recipe_and_buffer(tmp_path):
    run = tmp_path / "run"
    cli.main(["cdc"], "test", ["--preset", "tiny", "--out", str(run), "--eval-every", "1500"])
    profiler = load_script("benchmarks/profile_update.py")
    loaded = profiler.trained_recipe(run)
    saved = load_checkpoint(run / "checkpoints" / "last.pt")
    assert len(loaded.recipe.replay_buffer) == saved["replay_buffer"]["size"] > 0
    # Networks and their targets as saved, not a fresh initialisation.
    torch.testing.assert_close(
        loaded.recipe.state_dict()["loss_module"], saved["recipe"]["loss_module"]
    )
    with pytest.raises(ValueError, match="needs with_recipe=True"):
        load_run(run, make_run_env(run, 1, seed=0), with_replay_buffer=True)
    with pytest.raises(ValueError, match="trained with 4 agents: its critic and replay buffer"):
        load_run(run, make_run_env(run, 1, seed=0, n_agents=5), with_recipe=True)
    # Refused by task, not by a size mismatch, which tasks observing equal sizes would not have.
    with pytest.raises(ValueError, match="trained on formation; it cannot act in a line env"):
        load_run(run, make_env("line", 4, 1, seed=0))
    torch.save({"state_dict": {"weight": torch.ones(1)}}, run / "checkpoints" / "foreign.pt")
    with pytest.raises(ValueError, match=r"not a torchrl-cdc checkpoint.*keys: state_dict\)"):
        load_run(run, make_run_env(run, 1, seed=0), checkpoint="foreign.pt")
    ms, rows = profiler.profile_updates(loaded.recipe, updates=1, top=3)
    assert ms > 0 and len(rows) == 3

    bench = load_script("benchmarks/heat_kernel.py")
    strength = bench.trained_graphs(run, batch=16, seed=0, episodes=1)
    assert strength.shape == (16, 4, 4)
    latest = bench.latest_stable_index(strength)
    assert latest == latest_reference_index(strength)
    # The kernel is timed on the grid and delta the run trained with, not the defaults.
    import json

    config = json.loads((run / "config.json").read_text())
    config["algorithm_config"]["time_step"], config["algorithm_config"]["delta"] = 0.05, 0.1
    (run / "config.json").write_text(json.dumps(config))
    settings = bench.run_kernel_settings(run)
    assert settings["delta"] == 0.1 and float(settings["times"][0]) == pytest.approx(0.05)
    on_its_grid = bench.latest_stable_index(strength, **settings)
    assert on_its_grid == latest_reference_index(strength, **settings)


def test_profile_update_refuses_flags_it_would_ignore(monkeypatch, capsys):
    profiler = load_script("benchmarks/profile_update.py")
    for argv, says in (
        (["--run", "r", "--precision", "bfloat16"], "--precision applies to the default profile"),
        (["--batch-sizes", "8", "--precision", "bfloat16"], "not --run or --batch-sizes"),
        (["--run", "r", "--n-agents", "4"], "drop --n-agents"),
        (["--run", "r", "--batch-sizes", "8"], "drop --batch-sizes"),
        (["--run", "r", "--scenario", "line"], "drop --scenario"),
        (["--batch-sizes", "512", "512"], "needs two sizes or more"),
        (["--batch-sizes", "0", "8"], "must be at least 1"),
    ):
        monkeypatch.setattr("sys.argv", ["profile_update.py", *argv])
        with pytest.raises(SystemExit):
            profiler.main()
        assert says in capsys.readouterr().err


@pytest.mark.parametrize(
    "script, flags, message",
    [
        ("heat_kernel.py", ["--output", "{folder}/folder.json"], "folder.json is a folder"),
        ("heat_kernel.py", ["--reference-batch", "0"], "argument --reference-batch: must be at"),
        ("train_throughput.py", ["--repeats", "0"], "argument --repeats: must be at least 1"),
        ("env_throughput.py", ["--output", "{folder}/x.txt"], "must name a .json file"),
        (
            "learning_unchanged.py",
            ["--candidate", "a", "--reference", "b", "--output", "{folder}/file.json/x.json"],
            "is a file, not a folder",
        ),
    ],
)
def test_timing_scripts_refuse_an_unusable_output_or_count_before_any_work(
    tmp_path, monkeypatch, capsys, script, flags, message
):
    """They used to fail after minutes of timing (a folder as --output, a median of nothing).

    In this process (a subprocess per case paid the imports again, about 8 s each), with the
    results folder moved out of the repository in case a script does not refuse."""
    import sys

    (tmp_path / "file.json").write_text("")
    (tmp_path / "folder.json").mkdir()
    module = load_script(f"benchmarks/{script}")
    monkeypatch.setattr(sys.modules["common"], "RESULTS", tmp_path / "results")
    monkeypatch.setattr("sys.argv", [script, *(flag.format(folder=tmp_path) for flag in flags)])
    with pytest.raises(SystemExit) as exited:
        module.main()
    error = capsys.readouterr().err
    assert exited.value.code == 2 and message in error, error
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file.json", "folder.json"]
