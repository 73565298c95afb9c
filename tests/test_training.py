"""The trainer end to end on tiny budgets: outputs, resume, bad flags, loggers, evaluation."""

from __future__ import annotations

import importlib.util
import json
import os
import sys
from pathlib import Path

import pytest
import torch

from torchrl_cdc.envs import SCENARIOS
from torchrl_cdc.training import cli, load_run, make_run_env
from torchrl_cdc.training.checkpoint import load_checkpoint

ROOT = Path(__file__).resolve().parents[1]
OUTPUTS = (
    "config.json",
    "curves.csv",
    "eval.json",
    "learning_curve.png",
    "checkpoints/last.pt",
    "checkpoints/best.pt",
)


def tiny(out: Path, *extra: str) -> list[str]:
    return ["--preset", "tiny", "--out", str(out), "--logger", "csv", *extra]


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_tiny_run_writes_every_output(tmp_path, scenario):
    out = tmp_path / scenario
    report = cli.main(["cdc"], "test", tiny(out, "--scenario", scenario, "--n-agents", "4"))
    for name in OUTPUTS:
        assert (out / name).is_file(), name
    saved = json.loads((out / "eval.json").read_text())
    assert saved["frames"] == report["frames"] >= 3_000
    assert saved["scenario"] == scenario
    assert all(torch.isfinite(torch.tensor(v["mean"])) for v in saved["metrics"].values())
    assert saved["frames_per_second"] > 0
    config = json.loads((out / "config.json").read_text())
    assert config["train"]["scenario"] == scenario and config["algorithm_config"]["delta"] == 0.05
    assert config["code_version"]["commit"]
    # Another team size: the shared policy runs, unless the observation size depends on N.
    from torchrl_cdc.training import load_run, make_run_env

    env = make_run_env(out, 2, seed=0, n_agents=5)
    observation = ("agents", "observation")
    trained_dim = make_run_env(out, 2, seed=0).observation_spec[observation].shape[-1]
    if env.observation_spec[observation].shape[-1] == trained_dim:
        assert env.rollout(2, load_run(out, env).policy)["agents", "action"].shape[-2] == 5
    else:
        with pytest.raises(ValueError, match="do not transfer"):
            load_run(out, env)


def test_bfloat16_updates_train_float32_parameters(tmp_path, monkeypatch):
    from torchrl_cdc.algorithms.base import OffPolicyRecipe

    seen = []
    update = OffPolicyRecipe.learn

    def recording_learn(self, batch):
        seen.append(torch.is_autocast_enabled("cpu") and torch.get_autocast_dtype("cpu"))
        return update(self, batch)

    monkeypatch.setattr(OffPolicyRecipe, "learn", recording_learn)
    out = tmp_path / "bf16"
    cli.main(["cdc"], "test", tiny(out, "--precision", "bfloat16"))
    assert seen and all(dtype == torch.bfloat16 for dtype in seen)
    config = json.loads((out / "config.json").read_text())
    assert config["train"]["precision"] == "bfloat16"
    state = load_checkpoint(out / "checkpoints" / "last.pt")
    tensors = [v for v in _tensors(state) if v.is_floating_point()]
    assert tensors and all(t.dtype in (torch.float32, torch.float64) for t in tensors)


def _tensors(value):
    if isinstance(value, torch.Tensor):
        yield value
    elif isinstance(value, dict):
        for item in value.values():
            yield from _tensors(item)
    elif isinstance(value, (list, tuple)):
        for item in value:
            yield from _tensors(item)


def test_discrete_actions_run(tmp_path):
    out = tmp_path / "discrete"
    cli.main(["cdc"], "test", tiny(out, "--actions", "discrete"))
    assert (out / "eval.json").is_file()


def _train_until_killed(out: Path, monkeypatch, *extra: str) -> None:
    """A 4,000-frame tiny run interrupted during the update after 2,000 frames."""
    from torchrl_cdc.algorithms.cdc import CDCRecipe

    original_learn = CDCRecipe.learn

    def dying_learn(self, batch):
        if self.frames_seen >= 2_000:
            raise KeyboardInterrupt
        return original_learn(self, batch)

    with monkeypatch.context() as patch:
        patch.setattr(CDCRecipe, "learn", dying_learn)
        with pytest.raises(SystemExit, match="^130$"):
            cli.main(["cdc"], "test", tiny(out, "--frames", "4000", "--eval-every", "1000", *extra))


def test_resume_continues_a_killed_run(tmp_path, monkeypatch):
    out = tmp_path / "run"
    _train_until_killed(out, monkeypatch)
    killed = load_checkpoint(out / "checkpoints" / "last.pt")
    assert 0 < killed["frames_done"] < 4_000
    assert not (out / "eval.json").exists()

    # What the resumed process starts from is the saved state, all of it.
    restored = cli.trainer_from_flags(["cdc"], ["--resume", str(out)]).recipe.state_dict()
    torch.testing.assert_close(restored, killed["recipe"], rtol=0, atol=0)

    report = cli.main(["cdc"], "test", ["--resume", str(out)])
    assert report["frames"] == 4_000
    final = load_checkpoint(out / "checkpoints" / "last.pt")
    assert final["recipe"]["counters"]["frames_seen"] == 4_000
    # The restored optimisers counted on from the killed run's steps: one per update since.
    updates_since = (
        final["recipe"]["counters"]["updates_done"] - killed["recipe"]["counters"]["updates_done"]
    )
    assert updates_since > 0
    for optimizer in ("actor_optimizer", "critic_optimizer"):
        steps = {int(state["step"]) for state in (final["recipe"][optimizer]["state"].values())}
        steps_killed = {
            int(state["step"]) for state in (killed["recipe"][optimizer]["state"].values())
        }
        assert steps == {step + updates_since for step in steps_killed}


def test_a_run_saved_without_its_buffer_resumes_on_an_empty_one_and_says_so(
    tmp_path, monkeypatch, capsys
):
    out = tmp_path / "run"
    _train_until_killed(out, monkeypatch, "--no-save-buffer")
    assert "replay_buffer" not in load_checkpoint(out / "checkpoints" / "last.pt")
    capsys.readouterr()
    trainer = cli.trainer_from_flags(["cdc"], ["--resume", str(out)])
    assert "holds no replay buffer" in capsys.readouterr().err
    assert len(trainer.recipe.replay_buffer) == 0
    assert cli.main(["cdc"], "test", ["--resume", str(out)])["frames"] == 4_000


def test_a_run_with_its_buffer_in_the_legacy_file_resumes_with_that_buffer(tmp_path, monkeypatch):
    from torchrl_cdc.training.buffer_io import replay_buffer_state
    from torchrl_cdc.training.checkpoint import save_checkpoint

    out = tmp_path / "run"
    _train_until_killed(out, monkeypatch)
    # The layout of runs checkpointed before the buffer moved into last.pt.
    last = out / "checkpoints" / "last.pt"
    state = load_checkpoint(last)
    buffer = state.pop("replay_buffer")
    assert buffer["size"] > 0
    legacy = out / "checkpoints" / "replay_buffer.pt"
    save_checkpoint(legacy, buffer)
    save_checkpoint(last, state)

    restored = cli.trainer_from_flags(["cdc"], ["--resume", str(out)]).recipe.replay_buffer
    torch.testing.assert_close(replay_buffer_state(restored), buffer, rtol=0, atol=0)
    # Loading the run for analysis reads the same file, and only with last.pt.
    env = make_run_env(out, 1, seed=0)
    loaded = load_run(out, env, checkpoint="last.pt", with_recipe=True, with_replay_buffer=True)
    assert replay_buffer_state(loaded.recipe.replay_buffer)["size"] == buffer["size"]
    best = load_run(out, env, checkpoint="best.pt", with_recipe=True, with_replay_buffer=True)
    assert len(best.recipe.replay_buffer) == 0
    cli.main(["cdc"], "test", ["--resume", str(out)])
    # The buffer now lives in last.pt, so the old file goes.
    assert "replay_buffer" in load_checkpoint(last) and not legacy.exists()


def test_baseline_resume_reads_its_algorithm_from_the_run(tmp_path, capsys):
    baselines = ["maddpg", "ippo", "ippo_heat_kernel"]
    out = tmp_path / "maddpg"
    with pytest.raises(SystemExit):
        cli.main(baselines, "test", tiny(out))
    assert "--algorithm is required" in capsys.readouterr().err
    cli.main(baselines, "test", ["--algorithm", "maddpg", *tiny(out)])
    (out / "eval.json").unlink()  # as if it had been killed before the end
    with pytest.raises(SystemExit):
        cli.main(baselines, "test", ["--algorithm", "ippo", "--resume", str(out)])
    assert "does not match" in capsys.readouterr().err
    report = cli.main(baselines, "test", ["--resume", str(out)])
    assert report["algorithm"] == "maddpg" and (out / "eval.json").is_file()


def test_resume_of_a_finished_run_to_its_budget_returns_its_recorded_result(
    tmp_path, capsys, monkeypatch
):
    from torchrl_cdc.training import trainer

    out = tmp_path / "run"
    cli.main(["cdc"], "test", tiny(out))
    recorded = {name: (out / name).read_bytes() for name in ("eval.json", "config.json")}
    capsys.readouterr()
    # On other code: a second evaluation there would have replaced the recorded one.
    new_code = {**json.loads(recorded["config.json"])["code_version"], "commit": "a-later-one"}
    monkeypatch.setattr(trainer, "code_version", lambda root=None: dict(new_code))
    monkeypatch.setattr(trainer, "evaluate", lambda *args: pytest.fail("evaluated again"))
    report = cli.main(["cdc"], "test", ["--resume", str(out)])
    assert report == json.loads(recorded["eval.json"])
    assert "not recomputed" in capsys.readouterr().err
    for name, content in recorded.items():
        assert (out / name).read_bytes() == content, name


def test_resume_with_more_frames_extends_a_finished_run(tmp_path, capsys):
    out = tmp_path / "run"
    cli.main(["cdc"], "test", tiny(out))
    with pytest.raises(SystemExit):
        cli.main(["cdc"], "test", ["--resume", str(out), "--seed", "7", "--lr-actor", "0.1"])
    error = capsys.readouterr().err
    assert "--lr-actor, --seed" in error and "config.json" in error
    with pytest.raises(SystemExit):
        cli.main(["cdc"], "test", ["--resume", str(out), "--frames", "1000"])
    assert "already trained" in capsys.readouterr().err

    report = cli.main(["cdc"], "test", ["--resume", str(out), "--frames", "4500"])
    assert report["frames"] == 4_500
    config = json.loads((out / "config.json").read_text())
    assert config["train"]["frames"] == 4_500
    (change,) = config["budget_changes"]
    assert change["from_frames"] == 3_000 and change["to_frames"] == 4_500
    assert change["at_frames"] == 3_000 and change["code_version"]["commit"]
    # The extension kept the 3,000-frame result beside the new one.
    assert change["previous_result"] == "eval_3000.json"
    assert json.loads((out / "eval_3000.json").read_text())["frames"] == 3_000
    assert json.loads((out / "eval.json").read_text())["frames"] == 4_500
    final = load_checkpoint(out / "checkpoints" / "last.pt")
    assert final["recipe"]["counters"]["frames_seen"] == 4_500
    # What a hyperparameter search's restarted trial builds (it once started a new run).
    trainer = cli.trainer_from_flags(["cdc"], ["--resume", str(out), "--frames", "6000"])
    assert Path(trainer.out_dir) == out and trainer.config.frames == 6_000
    assert trainer.frames_done == 4_500


def test_records_name_the_code_the_process_loaded(tmp_path, monkeypatch):
    """A commit made while a run trains must not be credited with the run."""
    from torchrl_cdc.training import trainer

    calls = iter(range(100))

    def moving_checkout(root=None):
        return {"package": "0", "commit": f"commit-{next(calls)}", "dirty": False}

    monkeypatch.setattr(trainer, "code_version", moving_checkout)
    out = tmp_path / "run"
    report = cli.main(["cdc"], "test", tiny(out))
    loaded = json.loads((out / "config.json").read_text())["code_version"]["commit"]
    assert loaded == "commit-0"
    assert report["code_version"]["commit"] == loaded
    assert json.loads((out / "eval.json").read_text())["code_version"]["commit"] == loaded

    resumed = cli.main(["cdc"], "test", ["--resume", str(out), "--frames", "4500"])
    config = json.loads((out / "config.json").read_text())
    (change,) = config["budget_changes"]
    assert change["code_version"]["commit"] == resumed["code_version"]["commit"] != loaded
    (code_change,) = config["code_changes"]
    assert code_change["from_code_version"]["commit"] == loaded
    assert code_change["to_code_version"] == resumed["code_version"]
    assert code_change["at_frames"] == 3_000


def test_a_resume_on_other_code_is_recorded_even_to_the_same_budget(tmp_path, monkeypatch):
    from torchrl_cdc.training import trainer

    out = tmp_path / "run"
    _train_until_killed(out, monkeypatch)
    started = json.loads((out / "config.json").read_text())
    assert "code_changes" not in started
    new_code = {**started["code_version"], "commit": "a-later-commit"}
    monkeypatch.setattr(trainer, "code_version", lambda root=None: dict(new_code))
    cli.main(["cdc"], "test", ["--resume", str(out)])
    (code_change,) = json.loads((out / "config.json").read_text())["code_changes"]
    assert code_change["from_code_version"] == started["code_version"]
    assert code_change["to_code_version"] == new_code
    assert 0 < code_change["at_frames"] < 4_000


def test_existing_run_is_not_overwritten(tmp_path, capsys):
    out = tmp_path / "run"
    cli.main(["cdc"], "test", tiny(out))
    before = (out / "eval.json").read_bytes()
    with pytest.raises(SystemExit):
        cli.main(["cdc"], "test", tiny(out))
    assert "already holds a run" in capsys.readouterr().err
    assert (out / "eval.json").read_bytes() == before


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--scenario", "juggling"], "juggling"),
        (["--frames", "-5"], "frames"),
        (["--weighting", "telepathy"], "weighting"),
        (["--delta", "2"], "delta"),
        (["--logger", "paper"], "logger"),
        (["--precision", "float16"], "precision"),
        (["--hidden-sizes", "64,x"], "comma-separated"),
        (["--resume", "/nonexistent/run"], "config.json"),
        (["--collector", "multisync", "--collector-workers", "3"], "multiple of collector_workers"),
        (["--collector-workers", "4"], "multisync collector only"),
        (["--actions", "discrete", "--sigma-init", "0.5"], "sigma_init set the continuous"),
        # Settings the rest of the configuration leaves without effect.
        (["--weighting", "mean", "--delta", "0.1"], "--delta (only weighting 'heat'"),
        (["--weighting", "softmax", "--fixed-time", "2"], "--fixed-time"),
        (["--critic", "mlp", "--critic-hidden", "128"], "--critic-hidden (the MLP critic"),
        (["--critic", "mlp", "--shuffle-agents"], "--shuffle-agents"),
        (["--sigma-anneal-frames", "5000"], "nothing anneals"),
    ],
)
def test_bad_flags_give_clear_errors(tmp_path, capsys, flags, message):
    with pytest.raises(SystemExit) as raised:
        cli.main(["cdc"], "test", tiny(tmp_path / "bad", *flags))
    assert raised.value.code == 2
    assert message in capsys.readouterr().err


def test_a_refused_setting_is_reported_without_the_usage_page(tmp_path, capsys):
    # Flags that parse but ask for something refused: the message alone, not after the
    # 30-odd lines of usage (a misspelt flag keeps argparse's usage).
    with pytest.raises(SystemExit) as raised:
        cli.main(["cdc"], "test", tiny(tmp_path / "bad", "--delta", "2"))
    assert raised.value.code == 2
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1 and lines[0].endswith(": error: delta must be in (0, 1), got 2.0")


def test_a_budget_within_the_warm_up_is_refused_before_the_run_folder(tmp_path, capsys):
    out = tmp_path / "run"
    with pytest.raises(SystemExit):  # the default 10,000-frame warm-up: not one update
        cli.main(["cdc"], "test", ["--frames", "2000", "--num-envs", "10", "--out", str(out)])
    assert "within the 10,000-frame warm-up" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.parametrize("kind", ["wandb", "tensorboard"])
def test_a_missing_logger_package_is_refused_before_the_run_folder(
    tmp_path, capsys, monkeypatch, kind
):
    from torchrl_cdc.training import loggers

    real_find_spec = loggers.importlib.util.find_spec
    monkeypatch.setattr(
        loggers.importlib.util,
        "find_spec",
        lambda name, *args: None if name == kind else real_find_spec(name, *args),
    )
    with pytest.raises(SystemExit):
        cli.main(["cdc"], "test", tiny(tmp_path / "run", "--logger", kind))
    assert f"--logger {kind} needs {kind}" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


@pytest.mark.skipif(importlib.util.find_spec("wandb") is None, reason="wandb not installed")
def test_wandb_logger_runs_offline(tmp_path, monkeypatch):
    monkeypatch.delenv("WANDB_MODE", raising=False)
    monkeypatch.setenv("WANDB_SILENT", "true")
    out = tmp_path / "wandb_run"
    cli.main(["cdc"], "test", tiny(out, "--logger", "wandb"))
    assert any((out / "wandb").glob("offline-run-*"))


def test_evaluate_script_with_another_team_size(tmp_path):
    out = tmp_path / "run"
    cli.main(["cdc"], "test", tiny(out))
    sys.path.insert(0, str(ROOT / "examples"))
    try:
        import evaluate as evaluate_script
    finally:
        sys.path.pop(0)
    result = evaluate_script.main([str(out), "--n-agents", "6", "--episodes", "4"])
    assert result["n_agents"] == 6 and result["trained_n_agents"] == 4
    assert set(result["metrics"]) >= {"reward", "success", "time"}


@pytest.mark.parametrize(
    "flags",
    [["--collector", "multisync", "--collector-workers", "2"], ["--exploration", "ou"]],
)
def test_collector_and_exploration_options(tmp_path, flags):
    out = tmp_path / "options"
    report = cli.main(["cdc"], "test", tiny(out, "--frames", "1500", *flags))
    assert report["frames"] >= 1_500 and (out / "eval.json").is_file()


def test_multisync_workers_get_the_weights_after_each_update(tmp_path, monkeypatch):
    from torchrl.collectors import MultiSyncCollector

    from torchrl_cdc.algorithms.cdc import CDCRecipe

    calls, updates = [], []
    original = MultiSyncCollector.update_policy_weights_
    original_learn = CDCRecipe.learn

    def counting(self, *args, **kwargs):
        calls.append(len(updates))
        return original(self, *args, **kwargs)

    def learn(self, batch):
        info = original_learn(self, batch)
        if info:
            updates.append(self.updates_done)
        return info

    monkeypatch.setattr(MultiSyncCollector, "update_policy_weights_", counting)
    monkeypatch.setattr(CDCRecipe, "learn", learn)
    out = tmp_path / "multisync"
    flags = ["--frames", "2000", "--collector", "multisync", "--collector-workers", "2"]
    config = cli.main(["cdc"], "test", tiny(out, *flags))
    assert config["frames"] >= 2_000
    # One sync after every batch that updated, and none before the first update.
    assert updates and calls == list(range(1, len(updates) + 1))


@pytest.mark.parametrize(
    "text, value",
    [
        ("collisions=false", False),
        ("collisions=False", False),
        ("radius=0.5", 0.5),
        ("shape=[1, 2]", [1, 2]),
        ("name=ring", "ring"),
    ],
)
def test_scenario_kwargs_accept_json_and_python_literals(text, value):
    key, parsed = cli._scenario_kwarg(text)
    assert key == text.split("=")[0]
    assert parsed == value and type(parsed) is type(value)


@pytest.mark.parametrize(
    "kwarg, flag",
    [("max_steps=10", "--max-steps"), ("seed=3", "--seed"), ("n_agents=3", "--n-agents")],
)
def test_a_scenario_kwarg_that_is_a_run_setting_names_its_flag(tmp_path, capsys, kwarg, flag):
    """They clashed inside make_env's call: a bare TypeError traceback."""
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["cdc"], "test", tiny(out, "--scenario-kwarg", kwarg))
    assert exit_info.value.code == 2
    assert f"settings of the run, not of the task: set them with {flag}" in capsys.readouterr().err
    assert not out.exists()


def test_the_action_mode_has_one_flag(capsys):
    """--[no-]continuous-actions set the field --actions sets, and --actions won silently."""
    with pytest.raises(SystemExit):
        cli.build_parser(["cdc"], "").parse_args(["--actions", "discrete", "--continuous-actions"])
    assert "unrecognized arguments: --continuous-actions" in capsys.readouterr().err


def test_code_version_is_dirty_for_changed_code_but_not_for_new_results(tmp_path):
    import subprocess

    from torchrl_cdc.training.trainer import code_version

    def git(*args):
        subprocess.run(
            ["git", "-c", "user.name=t", "-c", "user.email=t@t", *args],
            cwd=tmp_path,
            check=True,
            capture_output=True,
        )

    results = tmp_path / "benchmarks" / "results"
    results.mkdir(parents=True)
    (results / "runs.jsonl").write_text("")
    (tmp_path / "module.py").write_text("x = 1\n")
    git("init", "-q")
    git("add", ".")
    git("commit", "-q", "-m", "start")
    (results / "runs.jsonl").write_text('{"run": "another"}\n')
    clean = code_version(tmp_path)
    assert len(clean["commit"]) == 40 and clean["dirty"] is False
    (tmp_path / "module.py").write_text("x = 2\n")
    assert code_version(tmp_path)["dirty"] is True
    # Installed as a package into an ignored folder of someone's repository (a .venv): that
    # repository's commit, "clean", was recorded as this code's.
    installed = tmp_path / ".venv" / "lib" / "python3" / "site-packages"
    installed.mkdir(parents=True)
    (tmp_path / ".gitignore").write_text(".venv/\n")
    assert code_version(installed)["commit"] == "unknown"


def test_a_run_whose_last_batch_is_evaluated_writes_last_pt_once_at_the_end(tmp_path, monkeypatch):
    """The evaluation saved last.pt, then the end of training saved the same state again,
    replay buffer included (hundreds of MB)."""
    from torchrl_cdc.training.trainer import Trainer

    saves = []
    original = Trainer._save

    def counted(self, name, with_buffer=True):
        saves.append((name, self.frames_done))
        return original(self, name, with_buffer)

    monkeypatch.setattr(Trainer, "_save", counted)
    cli.main(["cdc"], "test", tiny(tmp_path / "run"))  # 3,000 frames, evaluated every 1,500
    last_saves = [frames for name, frames in saves if name == "last.pt"]
    assert last_saves == sorted(set(last_saves)) and last_saves[-1] == 3_000


def test_a_run_saved_before_new_architecture_fields_loads_with_its_own(tmp_path):
    out = tmp_path / "run"
    cli.main(["cdc"], "test", tiny(out))
    config_path = out / "config.json"
    saved = json.loads(config_path.read_text())
    for name in ("strength_hidden_sizes", "critic_encoder", "critic_head_sizes"):
        del saved["algorithm_config"][name]
    config_path.write_text(json.dumps(saved))
    _, _, algo_config, _ = cli.load_run_configs(out)
    assert algo_config.strength_hidden_sizes == (64, 64)
    assert algo_config.critic_encoder is False
    assert algo_config.critic_head_sizes == (64,)


def test_help_shows_the_recipe_defaults_of_nested_configs():
    from torchrl_cdc.algorithms import OffPolicySchedule
    from torchrl_cdc.algorithms.cdc import CDC_SCHEDULE

    help_text = " ".join(cli.build_parser(["cdc"], "test").format_help().split())
    assert f"--batch-size BATCH_SIZE default: {CDC_SCHEDULE.batch_size}" in help_text
    assert f"--frames-per-update FRAMES_PER_UPDATE default: {CDC_SCHEDULE.frames_per_update}" in (
        help_text
    )
    assert CDC_SCHEDULE.batch_size != OffPolicySchedule().batch_size


def test_strength_hidden_sizes_none_means_one_linear_layer(tmp_path):
    out = tmp_path / "run"
    cli.main(["cdc"], "test", tiny(out, "--strength-hidden-sizes", "none"))
    saved = json.loads((out / "config.json").read_text())
    assert saved["algorithm_config"]["strength_hidden_sizes"] == []


def test_one_loader_rebuilds_a_run_for_any_team_size_and_falls_back_to_last(tmp_path):
    from torchrl_cdc.training import load_run, make_run_env

    out = tmp_path / "run"
    cli.main(["cdc"], "test", tiny(out, "--eval-every", "1500"))
    env = make_run_env(out, 3, seed=1, n_agents=6)
    assert env.full_action_spec["agents", "action"].shape[-2] == 6
    loaded = load_run(out, env)
    assert loaded.checkpoint.name == "best.pt" and loaded.algorithm == "cdc"
    assert loaded.train_config.n_agents == 4
    actions = env.rollout(2, loaded.policy)["agents", "action"]
    assert actions.shape[-2:] == (6, 2)
    (out / "checkpoints" / "best.pt").unlink()
    assert load_run(out, env).checkpoint.name == "last.pt"
    with pytest.raises(FileNotFoundError, match="not a torchrl-cdc run directory"):
        make_run_env(tmp_path, 3, seed=0)


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the fallback of a CPU-only machine")
def test_a_run_trained_on_cuda_evaluates_on_a_cpu_only_machine(tmp_path):
    from torchrl_cdc.training.evaluation import evaluate_run

    out = tmp_path / "run"
    cli.main(["cdc"], "test", tiny(out))
    config = json.loads((out / "config.json").read_text())
    config["train"]["device"] = "cuda:0"
    (out / "config.json").write_text(json.dumps(config))
    with pytest.warns(UserWarning, match="trained on 'cuda:0'.*loading it on the CPU"):
        result = evaluate_run(out, episodes=2)
    assert result["episodes"] == 2
    # An explicit device is taken as given, and one that can't be used is a clear error.
    with pytest.raises(ValueError, match="CUDA is not available"):
        evaluate_run(out, episodes=2, device="cuda:0")
    with pytest.raises(ValueError, match="'garbage' is not a torch device"):
        evaluate_run(out, episodes=2, device="garbage")


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")
def test_a_run_trained_on_cuda_resumes_on_the_cpu_when_told_and_records_the_move(tmp_path, capsys):
    out = tmp_path / "run"
    cli.main(["cdc"], "test", tiny(out))
    (out / "eval.json").unlink()  # as if it had been stopped before the end
    config = json.loads((out / "config.json").read_text())
    config["train"]["device"] = "cuda:0"
    (out / "config.json").write_text(json.dumps(config))
    with pytest.raises(SystemExit):
        cli.main(["cdc"], "test", ["--resume", str(out), "--frames", "4500"])
    error = capsys.readouterr().err
    assert "CUDA is not available" in error and f"--resume {out} --device cpu" in error

    report = cli.main(
        ["cdc"], "test", ["--resume", str(out), "--frames", "4500", "--device", "cpu"]
    )
    assert report["frames"] == 4_500
    config = json.loads((out / "config.json").read_text())
    assert config["train"]["device"] == "cpu"
    (move,) = config["device_changes"]
    assert (move["from_device"], move["to_device"], move["at_frames"]) == ("cuda:0", "cpu", 3_000)
    assert config["budget_changes"][0]["to_frames"] == 4_500


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")
def test_training_on_an_unusable_device_is_a_clear_error(tmp_path, capsys):
    with pytest.raises(SystemExit):
        cli.main(["cdc"], "test", [*tiny(tmp_path / "run"), "--device", "cuda"])
    assert "CUDA is not available" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["cdc"], "test", [*tiny(tmp_path / "run"), "--device", "garbage"])
    assert "'garbage' is not a torch device" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize(
    ("algorithms", "argv", "steps_per_batch"),
    [
        (["cdc"], [], 1),  # CDC: one update after every 100 frames
        (["cdc"], ["--steps-per-batch", "10"], 10),
        (["maddpg", "ippo"], ["--algorithm", "maddpg"], 10),
        (["maddpg", "ippo"], ["--algorithm", "ippo"], 60),
    ],
)
def test_each_recipe_collects_with_its_own_default_schedule(
    tmp_path, algorithms, argv, steps_per_batch
):
    args = cli.build_parser(algorithms, "test").parse_args([*argv, "--out", str(tmp_path / "r")])
    trainer = cli._new_trainer(args, algorithms, "test")
    assert trainer.config.steps_per_batch == steps_per_batch
    assert trainer.config.frames_per_batch == 100 * steps_per_batch


@pytest.mark.parametrize(
    ("algorithms", "argv", "batch_size", "frames_per_update"),
    [
        (["cdc"], [], 512, 25),  # CDC: four updates of 512 after every 100 frames
        (["cdc"], ["--frames-per-update", "100", "--batch-size", "1024"], 1024, 100),
        (["maddpg", "ippo"], ["--algorithm", "maddpg"], 1024, 100),  # the paper's
    ],
)
def test_each_off_policy_recipe_updates_on_its_own_default_schedule(
    tmp_path, algorithms, argv, batch_size, frames_per_update
):
    args = cli.build_parser(algorithms, "test").parse_args([*argv, "--out", str(tmp_path / "r")])
    schedule = cli._new_trainer(args, algorithms, "test").recipe.schedule
    assert (schedule.batch_size, schedule.frames_per_update) == (batch_size, frames_per_update)
    saved = json.loads((tmp_path / "r" / "config.json").read_text())
    assert saved["algorithm_config"]["schedule"]["batch_size"] == batch_size


def test_a_cdc_run_saved_on_the_papers_schedule_resumes_on_it(tmp_path):
    from torchrl_cdc.training.run_loader import load_run_configs

    out = tmp_path / "r"
    argv = ["--frames-per-update", "100", "--batch-size", "1024", "--out", str(out)]
    cli._new_trainer(cli.build_parser(["cdc"], "test").parse_args(argv), ["cdc"], "test")
    _, _, config, _ = load_run_configs(out)
    assert (config.schedule.batch_size, config.schedule.frames_per_update) == (1024, 100)


@pytest.mark.parametrize(
    ("recipe", "steps_per_batch", "expected"),
    [("cdc", None, 1), ("cdc", 10, 10), ("maddpg", None, 10), ("ippo", None, 60)],
)
def test_python_api_takes_the_recipes_schedule_like_the_command_line(
    tmp_path, recipe, steps_per_batch, expected
):
    from torchrl_cdc.algorithms import ALGORITHMS
    from torchrl_cdc.training import TrainConfig, Trainer

    spec = ALGORITHMS[recipe]
    config = TrainConfig(n_agents=3, num_envs=4, steps_per_batch=steps_per_batch, logger="none")
    algo = spec.config_cls()
    trainer = Trainer(
        config,
        lambda env: spec.recipe_cls(env, algo),
        tmp_path / "r",
        algorithm=recipe,
        algorithm_config=algo.to_dict(),
    )
    assert trainer.config.steps_per_batch == expected
    assert config.steps_per_batch == steps_per_batch  # the caller's config is left as given
    saved = json.loads((tmp_path / "r" / "config.json").read_text())
    assert saved["train"]["steps_per_batch"] == expected


def test_training_flags_are_not_abbreviated(capsys):
    """compare.py and sweep.py refuse the flags they set when passed on after --; an
    abbreviation (--see for --seed) would slip past them."""
    parser = cli.build_parser(["cdc"], "test")
    assert parser.parse_args(["--seed", "3"]).seed == 3
    with pytest.raises(SystemExit):
        parser.parse_args(["--see", "3"])
    assert "unrecognized arguments: --see 3" in capsys.readouterr().err


def test_steps_per_batch_must_be_positive_when_given():
    from torchrl_cdc.training import TrainConfig

    with pytest.raises(ValueError, match="steps_per_batch must be positive"):
        TrainConfig(steps_per_batch=0).validate()


def test_every_evaluated_policy_is_kept_and_can_be_evaluated_again(tmp_path, capsys):
    from torchrl_cdc.training.loggers import read_curves

    out = tmp_path / "run"
    cli.main(["cdc"], "test", tiny(out, "--eval-every", "1500"))
    evals = [row for row in read_curves(out / "curves.csv") if row["phase"] == "eval"]
    snapshots = sorted((out / "checkpoints").glob("policy_*.pt"))
    assert len(evals) >= 2 and len(snapshots) == len(evals)
    for row, path in zip(evals, snapshots):
        state = load_checkpoint(path)
        assert set(state) == {"policy", "frames_done", "eval_metrics"}
        assert state["frames_done"] == int(row["frames"])
        assert state["eval_metrics"]["reward"]["mean"] == pytest.approx(float(row["eval/reward"]))
    sys.path.insert(0, str(ROOT / "examples"))
    try:
        import evaluate as evaluate_script
    finally:
        sys.path.pop(0)
    first = snapshots[0]
    result = evaluate_script.main([str(out), "--checkpoint", first.name, "--episodes", "2"])
    assert result["checkpoint"] == first.name
    assert result["checkpoint_frames"] == int(evals[0]["frames"])
    with pytest.raises(SystemExit):
        evaluate_script.main([str(out), "--checkpoint", "policy_0000000007.pt"])
    assert f"it has: best.pt, last.pt, {first.name}" in capsys.readouterr().err

    quiet = tmp_path / "without"
    cli.main(["cdc"], "test", tiny(quiet, "--eval-every", "1500", "--no-keep-eval-policies"))
    assert not list((quiet / "checkpoints").glob("policy_*.pt"))


class _Stop(Exception):
    """Ends a resumed run right after the trainer restored its state."""


def test_the_best_evaluation_is_kept_past_worse_and_non_finite_ones(tmp_path, monkeypatch):
    """best.pt is the policy of the best evaluation reward (the paper's best model), not the
    latest; a non-finite evaluation (an infinite one would win a plain comparison) never
    replaces it; eval.json's metrics are best.pt's policy
    evaluated again, and last_metrics the final policy's."""
    from torchrl_cdc.training import trainer as trainer_module

    real_evaluate = trainer_module.evaluate
    scripted = iter([-5.0, -1.0, -3.0, float("inf"), float("nan")])
    calls = []

    def scripted_evaluate(policy, env, episodes):
        reward = next(scripted, -100.0 - len(calls))
        calls.append(({k: v.clone() for k, v in policy.state_dict().items()}, reward))
        return {**real_evaluate(policy, env, episodes), "reward": {"mean": reward, "std": 0}}

    monkeypatch.setattr(trainer_module, "evaluate", scripted_evaluate)
    out = tmp_path / "run"
    report = cli.main(["cdc"], "test", tiny(out, "--frames", "5000", "--eval-every", "1000"))
    best = load_checkpoint(out / "checkpoints" / "best.pt")
    last = load_checkpoint(out / "checkpoints" / "last.pt")
    assert best["frames_done"] == report["best_checkpoint_frames"] == 2_000
    (last_call, last_reward), (best_call, best_reward) = calls[-2:]
    torch.testing.assert_close(best_call, dict(best["policy"]), rtol=0, atol=0)
    torch.testing.assert_close(last_call, dict(last["policy"]), rtol=0, atol=0)
    assert report["metrics"]["reward"]["mean"] == best_reward
    assert report["last_metrics"]["reward"]["mean"] == last_reward
    saved = json.loads((out / "eval.json").read_text())
    assert saved["best_checkpoint_frames"] == 2_000


@pytest.mark.parametrize("killed", ["before_last_pt", "before_promotion"])
def test_a_new_best_belongs_to_the_last_pt_that_counts_it(tmp_path, monkeypatch, killed):
    """Killed between an evaluation's new best and the checkpoints, best.pt stays the best of
    the state a resume restores (the old order wrote best.pt first, so a kill in the slow
    last.pt save left a best policy from frames the resumed run trains again)."""
    from torchrl_cdc.training import trainer as trainer_module

    real_evaluate, calls = trainer_module.evaluate, iter(range(100))

    def improving(policy, env, episodes):  # every evaluation is a new best
        return {**real_evaluate(policy, env, episodes), "reward": {"mean": next(calls), "std": 0}}

    monkeypatch.setattr(trainer_module, "evaluate", improving)
    Trainer, real_save, real_replace = (
        trainer_module.Trainer,
        trainer_module.Trainer._save,
        os.replace,
    )

    def dying_save(self, name, with_buffer=True):
        if killed == "before_last_pt" and name == "last.pt" and self.frames_done >= 2_000:
            raise KeyboardInterrupt
        return real_save(self, name, with_buffer)

    def dying_replace(source, target):
        if killed == "before_promotion" and str(source).endswith("best.pt.pending"):
            if load_checkpoint(source)["frames_done"] >= 2_000:
                raise KeyboardInterrupt
        return real_replace(source, target)

    monkeypatch.setattr(Trainer, "_save", dying_save)
    monkeypatch.setattr(trainer_module.os, "replace", dying_replace)
    out = tmp_path / "run"
    with pytest.raises(SystemExit, match="^130$"):
        cli.main(["cdc"], "test", tiny(out, "--frames", "4000", "--eval-every", "1000"))
    assert load_checkpoint(out / "checkpoints" / "best.pt.pending")["frames_done"] == 2_000
    monkeypatch.setattr(Trainer, "_save", real_save)
    monkeypatch.setattr(trainer_module.os, "replace", real_replace)

    def stop(self, remaining):
        raise _Stop

    monkeypatch.setattr(Trainer, "_collect_and_learn", stop)
    with pytest.raises(_Stop):
        cli.main(["cdc"], "test", ["--resume", str(out)])
    last = load_checkpoint(out / "checkpoints" / "last.pt")
    best = load_checkpoint(out / "checkpoints" / "best.pt")
    assert (
        best["frames_done"]
        == last["best_frames"]
        == (1_000 if killed == "before_last_pt" else 2_000)
    )
    assert not (out / "checkpoints" / "best.pt.pending").exists()


@pytest.mark.parametrize("signal_name", ["SIGINT", "SIGTERM"])
def test_ctrl_c_stops_at_the_end_of_the_batch_and_saves_it(
    tmp_path, monkeypatch, capsys, signal_name
):
    """The first Ctrl-C (or a scheduler's SIGTERM, which killed the run at once and lost up to
    5 minutes) lets the batch finish (a state saved mid-update would resume into another run);
    the saved frame count is a whole number of batches."""
    import signal

    from torchrl_cdc.algorithms.cdc import CDCRecipe

    signum = getattr(signal, signal_name)
    original_learn = CDCRecipe.learn

    def interrupted_learn(self, batch):
        info = original_learn(self, batch)
        if self.frames_seen >= 1_500:  # after the update, before the trainer counts its frames
            signal.raise_signal(signum)
        return info

    monkeypatch.setattr(CDCRecipe, "learn", interrupted_learn)
    handler_before = signal.getsignal(signum)
    out = tmp_path / "run"
    with pytest.raises(SystemExit, match="^130$"):
        cli.main(["cdc"], "test", tiny(out, "--frames", "4000", "--eval-every", "1000"))
    output = capsys.readouterr()
    assert f"{signal_name}: stopping after this batch" in output.out
    assert f"stopped; continue with --resume {out}" in output.err
    last = load_checkpoint(out / "checkpoints" / "last.pt")
    assert last["frames_done"] == last["recipe"]["counters"]["frames_seen"] >= 1_500
    assert signal.getsignal(signum) is handler_before


def test_on_eval_sees_an_evaluation_its_checkpoint_already_holds(tmp_path):
    """A scheduler that stops a run in on_eval lost that evaluation: last.pt was saved after
    the hook, and the new best stayed pending."""
    seen = []

    def stop_at_first_eval(frames, metrics):
        last = load_checkpoint(tmp_path / "run" / "checkpoints" / "last.pt")
        seen.append((frames, last["frames_done"], last["best_frames"]))
        raise KeyboardInterrupt  # what a stopping scheduler does to the trainer

    trainer = cli.trainer_from_flags(
        ["cdc"], tiny(tmp_path / "run", "--eval-every", "1000"), on_eval=stop_at_first_eval
    )
    with pytest.raises(KeyboardInterrupt):
        trainer.train()
    assert seen == [(1_000, 1_000, 1_000)]
    assert (tmp_path / "run" / "checkpoints" / "best.pt").is_file()


def test_a_run_that_ignores_ctrl_c_keeps_ignoring_it(tmp_path, monkeypatch):
    """A background job (``cmd &`` in a script) starts with SIGINT ignored: the terminal's
    Ctrl-C, meant for the foreground, must not stop it."""
    import signal

    from torchrl_cdc.algorithms.cdc import CDCRecipe

    original_learn = CDCRecipe.learn
    raised = []

    def interrupted_learn(self, batch):
        if self.frames_seen >= 1_000 and not raised:
            raised.append(self.frames_seen)
            signal.raise_signal(signal.SIGINT)
        return original_learn(self, batch)

    monkeypatch.setattr(CDCRecipe, "learn", interrupted_learn)
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        report = cli.main(["cdc"], "test", tiny(tmp_path / "run"))
        assert signal.getsignal(signal.SIGINT) == signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, previous)
    assert raised and report["frames"] >= 3_000


def test_a_run_killed_in_its_final_evaluation_resumes_past_its_budget(tmp_path):
    """The collector finishes the batch that crosses --frames (IPPO: 2,502,000 of 2.5M)."""
    out = tmp_path / "run"
    cli.main(["cdc"], "test", tiny(out))
    config = json.loads((out / "config.json").read_text())
    config["train"]["frames"] = 2_950  # crossed by the last batch
    (out / "config.json").write_text(json.dumps(config))
    (out / "eval.json").unlink()  # killed during the final evaluation
    report = cli.main(["cdc"], "test", ["--resume", str(out)])
    assert report["frames"] == 3_000 and (out / "eval.json").is_file()


def test_the_training_return_is_the_mean_over_the_episodes_that_ended_in_the_batch():
    """``train/episode_return`` (the learning curve's training series): each finished
    episode's summed reward averaged over agents, then over the episodes that ended."""
    from tensordict import TensorDict

    from torchrl_cdc.training.trainer import _finished_episode_return

    episode_reward = torch.tensor([[1.0, 3.0], [10.0, 20.0], [-4.0, -6.0]]).reshape(3, 1, 2, 1)
    done = torch.tensor([True, False, True]).reshape(3, 1, 1)
    batch = TensorDict(
        {("next", "done"): done, ("next", "agents", "episode_reward"): episode_reward}, [3, 1]
    )
    assert _finished_episode_return(batch) == pytest.approx((2.0 + -5.0) / 2)
    batch["next", "done"] = torch.zeros_like(done)
    assert _finished_episode_return(batch) is None
