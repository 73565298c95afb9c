"""The Ray backends on a local Ray with 2 CPUs: compare.py's grid and sweep.py's search."""

from __future__ import annotations

import csv
import json
import os
import signal
import threading
import time
from pathlib import Path

import pytest
import ray
from scripts import load_script

ROOT = Path(__file__).resolve().parents[1]
TINY = ["--preset", "tiny"]
# One worker runs all of them (`make test` uses --dist loadgroup): one local Ray at a time.
pytestmark = pytest.mark.xdist_group("ray")


def load(name: str):
    return load_script(f"benchmarks/{name}.py")


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def compare_into(results: Path):
    compare = load("compare")
    compare.RESULTS, compare.RECORDS = results, results / "runs.jsonl"
    return compare


def records(compare) -> list[dict]:
    return [json.loads(line) for line in compare.RECORDS.read_text().splitlines()]


def test_a_ray_grid_writes_the_records_the_local_backend_writes(tmp_path, local_ray):
    pending = [("cdc", "formation", 4, seed, 3_000) for seed in (0, 1)]
    on_ray = compare_into(tmp_path / "ray")
    assert on_ray.run_pending_on_ray(pending, tmp_path / "ray_runs", TINY, False, None) == []
    local = compare_into(tmp_path / "local")
    assert local.run_pending(pending, tmp_path / "local_runs", TINY, False, jobs=1) == []
    ray_records = {r["run"]: r for r in records(on_ray)}
    local_records = {r["run"]: r for r in records(local)}
    assert (
        sorted(ray_records)
        == sorted(local_records)
        == [
            "cdc_formation_N4_s0_f3000",
            "cdc_formation_N4_s1_f3000",
        ]
    )
    for name, record in ray_records.items():
        assert sorted(record) == sorted(local_records[name])
        assert record["frames"] == local_records[name]["frames"] == 3_000
        assert sorted(record["metrics"]) == sorted(local_records[name]["metrics"])
        assert (tmp_path / "ray" / "runs" / name / "eval.json").is_file()
    # Submitting the same grid again finds nothing pending.
    assert {on_ray.run_name(*run) for run in pending} <= on_ray.recorded()


def test_a_ray_task_skips_a_claimed_run_and_a_failure_shows_the_trainers_error(
    tmp_path, local_ray, capsys
):
    compare = compare_into(tmp_path / "results")
    runs_dir = tmp_path / "runs"
    run = ("cdc", "formation", 4, 0, 3_000)
    with compare.claim(runs_dir, compare.run_name(*run)):  # another driver trains it
        assert compare.run_pending_on_ray([run], runs_dir, TINY, False, None) == []
    assert "skipped: cdc_formation_N4_s0_f3000 is being trained by" in capsys.readouterr().out
    assert not compare.RECORDS.exists()

    failed = compare.run_pending_on_ray([run], runs_dir, [*TINY, "--num-envs", "0"], False, None)
    assert failed == ["cdc_formation_N4_s0_f3000"]
    out = capsys.readouterr().out
    assert "failed (exit status 2); trainer output in" in out
    assert "num_envs must be positive" in out  # the trainer's own message, from its log


def _trainer_of(run_dir: Path) -> int | None:
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            command = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"train_cdc.py" in b" ".join(command) and str(run_dir).encode() in command:
            return int(entry.name)
    return None


def _parent_of(pid: int) -> int:
    status = Path(f"/proc/{pid}/status").read_text()
    return int(next(line.split()[1] for line in status.splitlines() if line.startswith("PPid")))


def test_a_killed_worker_is_retried_and_its_run_resumes(tmp_path, local_ray):
    compare = compare_into(tmp_path / "results")
    runs_dir = tmp_path / "runs"
    run = ("cdc", "formation", 4, 0, 8_000)
    out = runs_dir / compare.run_name(*run)
    flags = [*TINY, "--eval-every", "100000", "--checkpoint-every-seconds", "0.2"]
    failed: list[list[str]] = []
    driver = threading.Thread(
        target=lambda: failed.append(
            compare.run_pending_on_ray([run], runs_dir, flags, False, None)
        )
    )
    driver.start()
    deadline = time.monotonic() + 240
    while not (out / "checkpoints" / "last.pt").exists():
        assert time.monotonic() < deadline, "the run wrote no checkpoint"
        time.sleep(0.1)
    trainer = _trainer_of(out)
    assert trainer is not None
    worker = _parent_of(trainer)
    os.kill(worker, signal.SIGKILL)  # the Ray worker; the trainer dies with it
    driver.join(timeout=300)
    assert not driver.is_alive()
    assert failed == [[]]
    lines = records(compare)
    assert [r["run"] for r in lines] == [compare.run_name(*run)]
    assert lines[0]["frames"] == 8_000
    with (out / "curves.csv").open() as handle:
        train_frames = [int(r["frames"]) for r in csv.DictReader(handle) if r["phase"] == "train"]
    assert train_frames == sorted(set(train_frames))


def test_a_four_trial_sweep_writes_its_best_command_line(tmp_path, local_ray):
    sweep = load("sweep")
    summary = sweep.main(
        [
            *("--samples", "4", "--frames", "2000", "--eval-every", "1000"),
            *("--grace-frames", "1000", "--storage", str(tmp_path / "storage")),
            *("--output-dir", str(tmp_path / "results"), "--", *TINY),
        ]
    )
    assert len(summary["trials"]) == 4
    command = summary["best_command"]
    assert command.startswith("python examples/train_cdc.py --scenario formation --n-agents 4")
    for flag in ("--lr-actor", "--lr-critic", "--tau", "--delta"):
        assert flag in command
    table = (tmp_path / "results" / "sweep_formation_N4.md").read_text()
    assert command in table and table.count("\n| ") == 5  # header and 4 trials
    saved = json.loads((tmp_path / "results" / "sweep_formation_N4.json").read_text())
    assert saved["best_command"] == command


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--frames", "0"], "--frames must be positive"),
        (["--scenario", "formaton"], "--scenario must be one of"),
        (["--", "--seed", "3"], "--seed after -- is set by sweep.py"),
        (["--", "--lr-actor=0.1"], "--lr-actor after -- is set by sweep.py"),
        (["--", "--num-envs", "0"], "num_envs must be positive"),
        # The search samples --delta, which only the heat kernel reads.
        (["--", "--weighting", "mean"], "--delta (only weighting 'heat' reads it"),
        (["--resume"], "--resume: no search cdc_formation_N4"),
    ],
)
def test_a_sweep_that_every_trial_would_fail_is_refused_before_ray_starts(
    tmp_path, capsys, monkeypatch, flags, message
):
    sweep = load("sweep")
    monkeypatch.setattr(sweep, "run_search", lambda args: pytest.fail("the search started"))
    storage = tmp_path / "storage"
    with pytest.raises(SystemExit) as exit_info:
        sweep.main(["--storage", str(storage), "--output-dir", str(tmp_path / "out"), *flags])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err
    assert not storage.exists() and not (tmp_path / "out").exists()


def test_a_sweep_keeps_its_search_and_resumes_only_with_the_flags_it_started_with(
    tmp_path, capsys, monkeypatch
):
    sweep = load("sweep")

    class Started(Exception):
        pass

    def start(args):
        raise Started

    monkeypatch.setattr(sweep, "run_search", start)
    storage = tmp_path / "storage"
    argv = ["--storage", str(storage), "--output-dir", str(tmp_path / "out"), "--frames", "900"]
    with pytest.raises(Started):
        sweep.main(argv)
    flags = json.loads((storage / "cdc_formation_N4.flags.json").read_text())
    assert flags[flags.index("--frames") + 1] == "900"
    (storage / "cdc_formation_N4").mkdir()  # what Ray's Tuner made of it
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "sweep_formation_N4.json").write_text("{}")  # and what it wrote
    elsewhere = ["--storage", str(tmp_path / "other"), *argv[2:]]
    for again, message in (
        (argv, "holds a search already: continue it with --resume"),
        (elsewhere, "sweep_formation_N4.json holds another search's result"),
        ([*argv[:-1], "800", "--resume"], "--resume: cdc_formation_N4 was started with"),
        ([*argv, "--resume", "--", "--num-envs", "50"], "was started with"),
    ):
        with pytest.raises(SystemExit):
            sweep.main(again)
        assert message in capsys.readouterr().err
    with pytest.raises(Started):
        sweep.main([*argv, "--resume"])
    assert json.loads((storage / "cdc_formation_N4.flags.json").read_text()) == flags


def test_a_sweep_trial_restarted_in_its_folder_continues_its_run(tmp_path, monkeypatch):
    """``--resume`` of an errored search restarts its trials in their folders; the trial must
    continue the run there rather than be refused as a folder that already holds one."""
    from types import SimpleNamespace

    from ray import tune

    sweep = load("sweep")
    monkeypatch.setattr(
        tune, "get_context", lambda: SimpleNamespace(get_trial_dir=lambda: str(tmp_path))
    )
    reported = []
    monkeypatch.setattr(tune, "report", reported.append)
    fixed = ["--frames", "2000", "--eval-every", "1000", "--logger", "none", *TINY]
    sweep.trainable({"lr_actor": 1e-4}, fixed)
    (tmp_path / "run" / "eval.json").unlink()  # as if the trial had died before the end
    sweep.trainable({"lr_actor": 1e-4}, fixed)
    assert (tmp_path / "run" / "eval.json").is_file()
    # The second call continued from the 2,000-frame checkpoint: it trained nothing again, so it
    # reported no evaluation of its own (a fresh start would report 1,000 and 2,000 again).
    assert [r["frames"] for r in reported] == [1000, 2000]


def test_the_sweeps_best_trial_is_the_longest_trained_by_its_last_evaluation():
    # No Ray needed: summarise reads what Tune's results hold.
    import argparse
    from types import SimpleNamespace

    import pandas as pd

    sweep = load("sweep")

    def trial(lr: float, rewards: list[float]):
        history = pd.DataFrame({"eval_reward": rewards})
        frames = 100_000 * len(rewards)
        return SimpleNamespace(
            config={"lr_actor": lr},
            metrics_dataframe=history,
            metrics={"frames": frames},
            error=None,
        )

    results = [
        trial(1e-3, [-20.0, -5.0, -12.0]),  # spiked once, ends behind
        trial(2e-3, [-20.0, -9.0, -8.0]),
        trial(3e-3, [-4.0]),  # ASHA stopped it at its first rung
        SimpleNamespace(config={"lr_actor": 4e-3}, metrics_dataframe=None, metrics={}, error=None),
    ]
    args = argparse.Namespace(scenario="formation", n_agents=4, extra=[])
    summary = sweep.summarise(results, args)
    ranked = [(t["config"]["lr_actor"], t["final_eval_reward"]) for t in summary["trials"]]
    assert ranked == [(2e-3, -8.0), (1e-3, -12.0), (3e-3, -4.0), (4e-3, None)]
    assert summary["trials"][1]["best_eval_reward"] == -5.0
    assert "--lr-actor 0.002" in summary["best_command"]
