"""Fault injection on tiny runs: SIGKILL and resume, corrupted checkpoints, NaN losses."""

from __future__ import annotations

import csv
import json
import math
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from torchrl_cdc.objectives import CDCLoss
from torchrl_cdc.training import cli
from torchrl_cdc.training.buffer_io import replay_buffer_state
from torchrl_cdc.training.checkpoint import (
    load_checkpoint,
    rng_state,
    save_checkpoint,
    set_rng_state,
)
from torchrl_cdc.training.trainer import Trainer

ROOT = Path(__file__).resolve().parents[1]


def tiny(out: Path, *extra: str) -> list[str]:
    return ["--preset", "tiny", "--out", str(out), "--logger", "csv", *extra]


def assert_logs_increase_in_frames(out: Path) -> None:
    with (out / "curves.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert rows
    for phase in ("train", "eval"):
        frames = [int(row["frames"]) for row in rows if row["phase"] == phase]
        assert frames == sorted(set(frames)), f"{phase} rows not strictly increasing: {frames}"
    scalar_files = list((out / "logs").glob("*/scalars/**/*.csv"))
    assert scalar_files
    for path in scalar_files:
        steps = [int(line.split(",")[0]) for line in path.read_text().splitlines()]
        assert steps == sorted(set(steps)), f"{path.name}: {steps}"


def resume_trainer(out: Path) -> Trainer:
    algorithm, train_config, algo_config, _ = cli.load_run_configs(out)
    spec = cli.ALGORITHMS[algorithm]
    return Trainer(
        train_config,
        lambda env: spec.recipe_cls(env, algo_config),
        out,
        algorithm=algorithm,
        algorithm_config=algo_config.to_dict(),
        resume=True,
    )


def test_sigkill_at_a_random_point_then_resume_finishes_the_run(tmp_path):
    out = tmp_path / "run"
    frames = 8_000
    # Evaluations come only at the end, so the checkpoints that survive the kill are the
    # wall-clock ones.
    command = [
        sys.executable,
        str(ROOT / "examples" / "train_cdc.py"),
        *tiny(out, "--frames", str(frames), "--eval-every", "100000"),
        "--checkpoint-every-seconds",
        "0.2",
    ]
    environment = {**os.environ, "OMP_NUM_THREADS": "1"}
    process = subprocess.Popen(command, env=environment, stdout=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while not (out / "checkpoints" / "last.pt").exists() and process.poll() is None:
        assert time.monotonic() < deadline, "no checkpoint within 120 s"
        time.sleep(0.05)
    time.sleep(random.uniform(0.0, 1.5))
    process.send_signal(signal.SIGKILL)
    process.wait(timeout=30)
    assert process.returncode == -signal.SIGKILL, "the run ended before it could be killed"
    killed = load_checkpoint(out / "checkpoints" / "last.pt")
    assert 0 < killed["frames_done"] < frames
    assert not (out / "eval.json").exists()

    report = cli.main(["cdc"], "test", ["--resume", str(out)])
    assert report["frames"] == frames
    saved_report = json.loads((out / "eval.json").read_text())
    assert saved_report["frames"] == frames
    assert all(math.isfinite(stats["mean"]) for stats in saved_report["metrics"].values())
    assert_logs_increase_in_frames(out)


def test_resume_drops_what_was_logged_after_the_checkpoint(tmp_path):
    out = tmp_path / "run"
    cli.main(["cdc"], "test", tiny(out, "--eval-every", "1000"))
    checkpoint = load_checkpoint(out / "checkpoints" / "last.pt")
    # As a kill after more logging would leave it: rows past the checkpoint's frame.
    with (out / "curves.csv").open("a", newline="") as handle:
        handle.write("train,999999,1.0\n")
    scalar = next((out / "logs").glob("*/scalars/train/fps.csv"))
    scalar.write_text(scalar.read_text() + "999999,1.0\n")
    trainer = resume_trainer(out)
    assert trainer.frames_done == checkpoint["frames_done"]
    assert "999999" not in (out / "curves.csv").read_text()
    assert "999999" not in scalar.read_text()
    assert_logs_increase_in_frames(out)


@pytest.mark.parametrize(
    "change, named",
    [
        ({"train": {"seed": 7}}, "seed (0 in config.json, 7 given)"),
        ({"train": {"eval_every": 700}}, "eval_every"),
        ({"algorithm_config": {"gamma": 0.5}}, "gamma (0.95 in config.json, 0.5 given)"),
        ({"algorithm": "maddpg"}, "is a cdc run, not maddpg"),
    ],
)
def test_a_resume_from_python_refuses_settings_its_config_json_does_not_record(
    tmp_path, change, named
):
    """Only the CLI rebuilt the configs from config.json: a Trainer given other settings went
    on as another experiment, with config.json still recording the first."""
    from dataclasses import replace

    out = tmp_path / "run"
    cli.main(["cdc"], "test", tiny(out, "--frames", "4000", "--eval-every", "2000"))
    (out / "eval.json").unlink()  # an unfinished run, as a kill would leave it
    recorded = (out / "config.json").read_text()
    algorithm, train_config, algo_config, _ = cli.load_run_configs(out)
    train_config = replace(train_config, **change.get("train", {}))
    algo_config = replace(algo_config, **change.get("algorithm_config", {}))
    spec = cli.ALGORITHMS["cdc"]
    with pytest.raises(ValueError, match=re.escape(named)):
        Trainer(
            train_config,
            lambda env: spec.recipe_cls(env, algo_config),
            out,
            algorithm=change.get("algorithm", algorithm),
            algorithm_config=algo_config.to_dict(),
            resume=True,
        )
    assert (out / "config.json").read_text() == recorded
    # The budget and the device may change, as on the command line.
    train_config, algo_config = cli.load_run_configs(out)[1:3]
    trainer = Trainer(
        replace(train_config, frames=5_000),
        lambda env: spec.recipe_cls(env, algo_config),
        out,
        algorithm=algorithm,
        algorithm_config=algo_config.to_dict(),
        resume=True,
    )
    assert trainer.config.frames == 5_000


def test_a_run_being_trained_refuses_a_second_trainer_before_it_writes(tmp_path, capsys):
    """A hand-started --resume beside a live run truncated its logs and interleaved its
    checkpoints; now the folder is claimed while a trainer trains it."""
    from torchrl_cdc.training.run_lock import RunClaimed, claim

    out = tmp_path / "run"
    cli.main(["cdc"], "test", tiny(out, "--frames", "4000", "--eval-every", "2000"))
    (out / "eval.json").unlink()
    before = {path: path.read_bytes() for path in out.rglob("*") if path.is_file()}
    with claim(out / "training.lock", "the live run"):
        with pytest.raises(SystemExit):
            cli.main(["cdc"], "test", ["--resume", str(out)])
        assert "is being trained by" in capsys.readouterr().err
    after = {path: path.read_bytes() for path in out.rglob("*") if path.is_file()}
    assert after == before
    trainer = resume_trainer(out)  # and a claim taken after a trainer was built stops train()
    with claim(out / "training.lock", "the live run"):
        with pytest.raises(RunClaimed, match="being trained by"):
            trainer.train()
    del trainer
    report = cli.main(["cdc"], "test", ["--resume", str(out)])  # released: it trains
    assert report["frames"] == 4_000
    assert not (out / "training.lock").exists()


def test_a_resumed_replay_buffer_has_the_same_contents_in_the_same_order(tmp_path):
    out = tmp_path / "run"
    # A buffer smaller than the run, so its write cursor has wrapped around.
    args = tiny(out, "--frames", "3000", "--buffer-size", "1200")
    parser = cli.build_parser(["cdc"], "test")
    trainer = cli._new_trainer(parser.parse_args(args), ["cdc"], "test")
    trainer.train()
    before = replay_buffer_state(trainer.recipe.replay_buffer)
    assert before["size"] == 1200
    resumed = resume_trainer(out)
    after = replay_buffer_state(resumed.recipe.replay_buffer)
    assert after["size"] == before["size"]
    assert sorted(after["data"]) == sorted(before["data"])
    for key, value in before["data"].items():
        torch.testing.assert_close(after["data"][key], value, rtol=0, atol=0)
    # New transitions overwrite the oldest first, as they would have without the restart.
    new = trainer.recipe.replay_buffer.storage[torch.arange(100)].exclude("index")
    trainer.recipe.replay_buffer.extend(new.clone())
    resumed.recipe.replay_buffer.extend(new.clone())
    continued = replay_buffer_state(trainer.recipe.replay_buffer)["data"]
    for key, value in replay_buffer_state(resumed.recipe.replay_buffer)["data"].items():
        torch.testing.assert_close(value, continued[key], rtol=0, atol=0)


def test_saved_buffer_of_a_24k_frame_run_is_small(tmp_path):
    out = tmp_path / "run"
    cli.main(
        ["cdc"],
        "test",
        tiny(out, "--frames", "24000", "--num-envs", "100", "--eval-every", "100000"),
    )
    state = load_checkpoint(out / "checkpoints" / "last.pt")
    assert state["replay_buffer"]["size"] == 24_000
    assert (out / "checkpoints" / "last.pt").stat().st_size < 50 * 2**20


@pytest.mark.parametrize("damage", ["truncate", "garbage"])
def test_a_damaged_checkpoint_gives_a_clear_error(tmp_path, capsys, damage):
    out = tmp_path / "run"
    cli.main(["cdc"], "test", tiny(out, "--frames", "1500", "--eval-every", "1000"))
    (out / "eval.json").unlink()
    last = out / "checkpoints" / "last.pt"
    data = last.read_bytes()
    last.write_bytes(data[: len(data) // 2] if damage == "truncate" else b"not a checkpoint" * 64)
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["cdc"], "test", ["--resume", str(out)])
    assert exit_info.value.code == 2
    assert "truncated or corrupted" in capsys.readouterr().err


def test_an_intact_file_the_safe_loader_refuses_is_not_called_damaged(tmp_path):
    """Every refusal read "truncated or corrupted ... damaged after it was saved", and cut off
    the line naming the refused object: a user could delete a good file on that advice."""
    from torchrl_cdc.training.checkpoint import CorruptCheckpointError

    path = tmp_path / "other_tool.pt"
    torch.save({"state": np.ones(3)}, path)
    with pytest.raises(CorruptCheckpointError) as error:
        load_checkpoint(path)
    assert "not a checkpoint of this package" in str(error.value)
    assert "Unsupported global" in str(error.value) and "numpy" in str(error.value)
    assert "damaged" not in str(error.value)


def test_a_failed_write_keeps_the_previous_file_and_leaves_no_partial_one(tmp_path):
    from torchrl_cdc.training.checkpoint import replaced_atomically, save_checkpoint

    path = tmp_path / "last.pt"
    save_checkpoint(path, {"frames_done": 1})
    with pytest.raises(OSError, match="No space left"):
        with replaced_atomically(path) as tmp:
            tmp.write_bytes(b"half a checkpoint")
            raise OSError(28, "No space left on device")
    assert load_checkpoint(path) == {"frames_done": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["last.pt"]


def test_a_process_that_never_used_cuda_saves_no_cuda_generator_state(monkeypatch):
    """Reading the CUDA generators initialises CUDA: a CPU run on a GPU machine took a GPU
    context at its first checkpoint, or failed where another job held the GPU."""
    from torchrl_cdc.training.checkpoint import rng_state

    def initialise(*args, **kwargs):
        raise RuntimeError("CUDA-capable device(s) is/are busy or unavailable")

    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "is_initialized", lambda: False)
    monkeypatch.setattr(torch.cuda, "get_rng_state_all", initialise)
    assert "cuda" not in rng_state()


def test_resume_from_a_policy_only_last_pt_says_what_it_is(tmp_path, capsys):
    """A policy file copied into place as last.pt gave a KeyError: 'recipe' traceback."""
    from torchrl_cdc.training.checkpoint import save_policy

    out = tmp_path / "run"
    cli.main(["cdc"], "test", tiny(out, "--frames", "1500", "--eval-every", "1000"))
    (out / "eval.json").unlink()
    last = out / "checkpoints" / "last.pt"
    save_policy(out / "checkpoints" / "best.pt", last)
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["cdc"], "test", ["--resume", str(out)])
    assert exit_info.value.code == 2
    assert "is not a training checkpoint (it has no best_eval_reward" in capsys.readouterr().err


def test_a_nan_loss_stops_the_run_and_keeps_the_last_good_checkpoint(tmp_path, capsys, monkeypatch):
    out = tmp_path / "run"
    original_forward = CDCLoss.forward
    calls = [0]

    def poisoned_forward(self, tensordict):
        losses = original_forward(self, tensordict)
        calls[0] += 1
        if calls[0] >= 15:  # after the checkpoint of the evaluation at 1,000 frames
            losses["loss_value"] = losses["loss_value"] * float("nan")
        return losses

    monkeypatch.setattr(CDCLoss, "forward", poisoned_forward)
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["cdc"], "test", tiny(out, "--eval-every", "1000"))
    assert exit_info.value.code == 1
    message = capsys.readouterr().err
    assert "loss_value" in message and "frame" in message and "last.pt" in message
    assert not (out / "eval.json").exists()
    for name in ("last.pt", "best.pt"):
        state = load_checkpoint(out / "checkpoints" / name)
        assert state["frames_done"] == 1_000
        assert all(torch.isfinite(p).all() for p in state["policy"].values())
    last = load_checkpoint(out / "checkpoints" / "last.pt")
    assert all(
        torch.isfinite(v).all()
        for v in last["recipe"]["loss_module"].values()
        if v.is_floating_point()
    )


def test_a_run_killed_before_its_first_checkpoint_starts_again_on_resume(tmp_path, capsys):
    out = tmp_path / "run"
    cli.main(["cdc"], "test", tiny(out))
    # What a kill before the first checkpoint leaves: the configuration and some curves.
    for path in (out / "checkpoints").iterdir():
        path.unlink()
    (out / "eval.json").unlink()
    report = cli.main(["cdc"], "test", ["--resume", str(out)])
    assert "before its first checkpoint" in capsys.readouterr().out
    assert report["frames"] == 3_000
    assert_logs_increase_in_frames(out)


def _draws() -> tuple:
    cuda = torch.cuda.is_available()
    return (
        torch.rand(3).tolist(),
        torch.rand(3, device="cuda").tolist() if cuda else None,
        np.random.rand(3).tolist(),
        random.random(),
    )


@pytest.mark.parametrize(
    "map_location",
    [
        "cpu",
        pytest.param(
            "cuda", marks=pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
        ),
    ],
)
def test_every_generator_resumes_from_a_checkpoint(tmp_path, map_location):
    """A resume draws what the run would have drawn, also when the checkpoint is mapped to the
    run's CUDA device (the generators take CPU states only)."""
    save_checkpoint(tmp_path / "last.pt", {"rng": rng_state()})
    expected = _draws()
    state = load_checkpoint(tmp_path / "last.pt", map_location=map_location)
    set_rng_state(state["rng"])
    assert _draws() == expected


def _contents(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("finished") / "run"
    cli.main(["cdc"], "test", tiny(out))
    return out


@pytest.mark.parametrize("kept", ["results copy", "shipped policy"])
def test_resume_refuses_a_finished_run_without_its_training_state(
    finished_run, tmp_path, capsys, kept
):
    """A folder of benchmarks/results/runs/ (no checkpoints) or a shipped policy (best.pt only)
    must not be taken for a run killed before its first checkpoint and trained over."""
    copy = tmp_path / "copy"
    shutil.copytree(finished_run, copy)
    (copy / "checkpoints" / "last.pt").unlink()
    if kept == "results copy":
        shutil.rmtree(copy / "checkpoints")
    before = _contents(copy)
    with pytest.raises(SystemExit):
        cli.main(["cdc"], "test", ["--resume", str(copy), "--frames", "4500"])
    assert "finished run without its training state" in capsys.readouterr().err
    assert _contents(copy) == before


def test_resume_refuses_an_unfinished_run_whose_last_checkpoint_was_deleted(
    finished_run, tmp_path, capsys
):
    """best.pt is promoted only with a last.pt, so a run holding it had a checkpoint: taking
    it for one stopped before its first would train over its best policy."""
    copy = tmp_path / "copy"
    shutil.copytree(finished_run, copy)
    (copy / "checkpoints" / "last.pt").unlink()
    (copy / "eval.json").unlink()
    before = _contents(copy)
    with pytest.raises(SystemExit):
        cli.main(["cdc"], "test", ["--resume", str(copy)])
    assert "has checkpoints/best.pt but no checkpoints/last.pt" in capsys.readouterr().err
    assert _contents(copy) == before


@pytest.mark.parametrize("left", ["config.json", "curves.csv", "eval.json", "checkpoints/best.pt"])
def test_a_new_run_refuses_a_folder_holding_any_part_of_a_run(finished_run, tmp_path, capsys, left):
    out = tmp_path / "out"
    (out / "checkpoints").mkdir(parents=True)
    shutil.copy(finished_run / left, out / left)
    before = _contents(out)
    with pytest.raises(SystemExit):
        cli.main(["cdc"], "test", tiny(out))
    assert f"already holds a run ({left})" in capsys.readouterr().err
    assert _contents(out) == before


@pytest.mark.parametrize("out", ["a_file", "a_file/run"])
def test_a_new_run_refuses_an_out_that_is_or_lies_under_a_file(tmp_path, capsys, out):
    (tmp_path / "a_file").write_text("mine")
    with pytest.raises(SystemExit):
        cli.main(["cdc"], "test", tiny(tmp_path / out))
    assert "a_file is a file, not a folder" in capsys.readouterr().err
    assert (tmp_path / "a_file").read_text() == "mine"


@pytest.mark.parametrize(
    "bad, says",
    [
        (["--scenario", "nosuch"], "nosuch"),
        (["--scenario-kwarg", "bogus=1"], "bogus"),
        (["--batch-size", "0"], "batch_size must be positive"),
    ],
)
def test_a_run_that_fails_to_start_leaves_no_folder(tmp_path, capsys, bad, says):
    with pytest.raises(SystemExit) as refused:
        cli.main(["cdc"], "test", [*tiny(tmp_path / "run"), *bad])
    assert refused.value.code == 2 and says in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_a_baseline_refuses_another_algorithms_flags(tmp_path, capsys):
    baselines = ["maddpg", "ippo", "ippo_heat_kernel"]
    argv = [*tiny(tmp_path / "run"), "--algorithm", "ippo", "--batch-size", "64"]
    with pytest.raises(SystemExit):
        cli.main(baselines, "test", argv)
    assert "--batch-size: not a setting of ippo" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()
    maddpg_flags = ["--algorithm", "maddpg", "--batch-size", "64"]
    assert cli.configs_from_flags(baselines, maddpg_flags)[2].schedule.batch_size == 64


@pytest.mark.parametrize(
    "damage", ["{}", '{"algorithm": "cdc"', '{"algorithm": "cdc", "train": 3}']
)
def test_a_damaged_config_json_gives_a_clear_error(finished_run, tmp_path, capsys, damage):
    from torchrl_cdc.training.evaluation import evaluate_run

    copy = tmp_path / "copy"
    shutil.copytree(finished_run, copy)
    (copy / "config.json").write_text(damage)
    with pytest.raises(SystemExit):
        cli.main(["cdc"], "test", ["--resume", str(copy)])
    assert f"{copy / 'config.json'} is damaged" in capsys.readouterr().err
    with pytest.raises(ValueError, match="is damaged or not a torchrl-cdc run"):
        evaluate_run(copy, episodes=2)


def test_a_config_json_with_settings_this_code_does_not_know_is_refused(finished_run, tmp_path):
    """They were dropped: the run loaded, and resumed, with today's defaults in their place."""
    from torchrl_cdc.training.evaluation import evaluate_run

    copy = tmp_path / "copy"
    shutil.copytree(finished_run, copy)
    saved = json.loads((copy / "config.json").read_text())
    saved["algorithm_config"]["renamed_since"] = 3
    (copy / "config.json").write_text(json.dumps(saved))
    with pytest.raises(ValueError, match=r"config.json: settings \['renamed_since'\] of CDCConfig"):
        evaluate_run(copy, episodes=2)


def test_an_archived_result_is_never_replaced(tmp_path):
    """Extended, cut back to its own budget and extended again, a run archived its second
    eval.json onto the first's eval_<frames>.json."""
    from torchrl_cdc.training.trainer import _free_name

    first = tmp_path / "eval_2500000.json"
    assert _free_name(first) == first
    first.write_text("{}")
    assert _free_name(first) == tmp_path / "eval_2500000_2.json"
