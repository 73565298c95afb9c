"""Shipped policies: exporting a run, loading it by name, evaluating it from the script."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
import torch
from scripts import load_script

import torchrl_cdc.pretrained as pretrained
from torchrl_cdc.training import cli
from torchrl_cdc.training.checkpoint import load_checkpoint

ROOT = Path(__file__).resolve().parents[1]


def test_an_exported_run_loads_by_name_with_its_policy_alone(tmp_path, monkeypatch, capsys):
    run = tmp_path / "run"
    cli.main(["cdc"], "test", ["--preset", "tiny", "--out", str(run), "--eval-every", "1500"])
    shipped = tmp_path / "pretrained"
    shipped.mkdir()
    monkeypatch.setattr(pretrained, "PRETRAINED_DIR", shipped)
    exporter = load_script("benchmarks/export_pretrained.py")
    monkeypatch.setattr(exporter, "PRETRAINED_DIR", shipped)
    folder = exporter.export(run, "tiny_formation")
    with pytest.raises(FileExistsError, match="--force replaces it"):
        exporter.export(run, "tiny_formation")
    (folder / "notes.txt").write_text("from the policy shipped before")
    assert exporter.export(run, "tiny_formation", force=True) == folder
    assert not (folder / "notes.txt").exists()  # replaced whole
    # A failed export leaves the shipped policy as it was, and no partial folder.
    import shutil

    broken = tmp_path / "broken"
    shutil.copytree(run, broken)
    (broken / "config.json").unlink()
    with pytest.raises(FileNotFoundError, match="no config.json"):
        exporter.export(broken, "tiny_formation", force=True)
    assert sorted(p.name for p in shipped.iterdir()) == ["tiny_formation"]
    assert (folder / "checkpoints" / "best.pt").is_file()
    for bad_name in ("../outside", "pretrained/nested", str(tmp_path / "abs"), ""):
        with pytest.raises(ValueError, match="plain folder name"):
            exporter.export(run, bad_name)
    assert not (tmp_path / "outside").exists() and not (tmp_path / "abs").exists()
    assert pretrained.available() == ["tiny_formation"]
    state = load_checkpoint(folder / "checkpoints" / "best.pt")
    assert set(state) == {"policy", "frames_done"}
    original = load_checkpoint(run / "checkpoints" / "best.pt")
    for key, value in original["policy"].items():
        torch.testing.assert_close(state["policy"][key], value)

    loaded, env = pretrained.load_pretrained("tiny_formation", n_agents=5, num_envs=2)
    assert env.rollout(3, loaded.policy)["agents", "action"].shape[-2:] == (5, 2)
    with pytest.raises(ValueError, match="available: tiny_formation"):
        pretrained.pretrained_run_dir("nope")

    sys.path.insert(0, str(ROOT / "examples"))
    try:
        evaluate = load_script("examples/evaluate.py")
    finally:
        sys.path.pop(0)
    monkeypatch.setattr(evaluate, "pretrained_run_dir", pretrained.pretrained_run_dir)
    gif = tmp_path / "episode.gif"
    result = evaluate.main(["--pretrained", "tiny_formation", "--episodes", "3", "--gif", str(gif)])
    assert result["trained_n_agents"] == 4 and result["episodes"] == 3
    assert gif.stat().st_size > 0
    assert "tiny_formation: 3 greedy episodes: reward" in capsys.readouterr().out

    # Output paths that can't be written are refused before the evaluation, not after it.
    (tmp_path / "a_file").write_text("")
    analysis_gif = run / "analysis" / "episode_0.gif"  # what analyse_communication drew
    analysis_gif.parent.mkdir(exist_ok=True)
    analysis_gif.write_bytes(b"GIF89a")
    for flag, bad, says in (
        ("--gif", tmp_path / "episode.txt", "must name a .gif file"),
        ("--gif", tmp_path / "a_file" / "episode.gif", "is a file, not a folder"),
        ("--json", tmp_path, "must name a .json file"),
        ("--json", run / "eval.json", "would replace the run's own record"),
        ("--json", run / "eval_2500000.json", "would replace the run's own record"),
        ("--gif", analysis_gif, "would replace the run's analysis"),
    ):
        with pytest.raises(SystemExit):
            evaluate.main(["--pretrained", "tiny_formation", flag, str(bad)])
        assert says in capsys.readouterr().err
    assert json.loads((run / "eval.json").read_text())["algorithm"] == "cdc"
    # Evaluation needs no matplotlib; a GIF does, and is refused up front without it.
    real_find_spec = evaluate.importlib.util.find_spec
    monkeypatch.setattr(
        evaluate.importlib.util,
        "find_spec",
        lambda name, *args: None if name == "matplotlib" else real_find_spec(name, *args),
    )
    with pytest.raises(SystemExit):
        evaluate.main(["--pretrained", "tiny_formation", "--gif", str(gif)])
    assert "--gif needs matplotlib" in capsys.readouterr().err


@pytest.mark.parametrize("name", pretrained.available())
def test_shipped_policies_still_solve_their_task(name):
    """The shipped weights load into today's modules and still do what they did in training."""
    trained = json.loads((pretrained.pretrained_run_dir(name) / "eval.json").read_text())
    from torchrl_cdc.training.evaluation import evaluate_run

    result = evaluate_run(pretrained.pretrained_run_dir(name), episodes=50)
    metric = trained["primary_metric"]
    # At most 2 of the 50 greedy episodes may differ from training's 100-episode share, and the
    # reward (which moves before success does) within 0.5: about 1.5 standard errors of the
    # difference between these episodes and training's own (another seed's).
    assert result["metrics"][metric]["mean"] >= trained["metrics"][metric]["mean"] - 0.04
    assert result["metrics"]["reward"]["mean"] == pytest.approx(
        trained["metrics"]["reward"]["mean"], abs=0.5
    )


@pytest.mark.parametrize("weights", ["another task's policy", "other networks' weights"])
def test_a_checkpoint_that_does_not_fit_its_runs_configuration_is_named(tmp_path, weights):
    import shutil

    from torchrl_cdc.training import load_run, make_run_env
    from torchrl_cdc.training.checkpoint import save_checkpoint

    run = tmp_path / "formation_N4"
    shutil.copytree(pretrained.pretrained_run_dir("formation_N4"), run)
    best = run / "checkpoints" / "best.pt"
    if weights == "another task's policy":  # Line's observation is smaller than Formation's
        shutil.copy(pretrained.pretrained_run_dir("line_N4") / "checkpoints" / "best.pt", best)
    else:
        save_checkpoint(best, {"policy": {"actor.weight": torch.zeros(2, 2)}, "frames_done": 0})
    with pytest.raises(ValueError, match=r"best.pt does not fit the cdc networks that .*config"):
        load_run(run, make_run_env(run, 1, seed=0))
