"""benchmarks/compare.py: run names by budget, and continuing a finished shorter run."""

from __future__ import annotations

import importlib.util
import json
import re
import sys
from pathlib import Path

from scripts import load_script

ROOT = Path(__file__).resolve().parents[1]


def load_compare():
    return load_script("benchmarks/compare.py")


def test_a_non_protocol_budget_is_part_of_the_run_name():
    compare = load_compare()
    assert compare.run_name("cdc", "formation", 4, 0) == "cdc_formation_N4_s0"
    assert compare.run_name("cdc", "formation", 4, 0, 2_500_000) == "cdc_formation_N4_s0"
    assert compare.run_name("cdc", "formation", 10, 1, 1_500_000) == "cdc_formation_N10_s1"
    assert compare.run_name("cdc", "formation", 4, 0, 3_500_000) == "cdc_formation_N4_s0_f3500000"


def test_the_protocol_budget_is_the_papers_episodes_times_the_horizon():
    # Section 4.2: 50,000 episodes (basic Navigation 100,000) and 30,000 at the scalable
    # sizes; Navigation's episodes last 25 steps, the others' 50.
    compare = load_compare()
    budgets = {
        (task, n): compare.default_frames(task, n)
        for task, n in [("navigation", 3), ("navigation", 10), ("formation", 4), ("line", 10)]
    }
    assert budgets == {
        ("navigation", 3): 2_500_000,
        ("navigation", 10): 750_000,
        ("formation", 4): 2_500_000,
        ("line", 10): 1_500_000,
    }
    assert compare.default_frames("pack", 4) == 2_500_000
    assert compare.default_frames("pack", 8) == 1_500_000
    assert compare.run_name("maddpg", "navigation", 10, 0, 1_500_000).endswith("_f1500000")


def finished_formation_run(tmp_path: Path, frames: int, command: str) -> Path:
    """``runs/cdc_formation_N10_s0`` with the eval.json of a finished run of ``frames``."""
    out = tmp_path / "runs" / "cdc_formation_N10_s0"
    out.mkdir(parents=True)
    report = {"algorithm": "cdc", "frames": frames, "command": command}
    report |= {"train_seconds": 1.0, "frames_per_second": 1.0, "code_version": {}}
    report |= {"metrics": {}, "primary_metric": "success"}
    (out / "eval.json").write_text(json.dumps(report))
    return out


def test_a_record_says_protocol_budget_for_the_frames_the_run_trained(tmp_path):
    compare = load_compare()
    compare.RESULTS = tmp_path / "results"
    command = "train_cdc.py --scenario formation --n-agents 10 --seed 0 --frames 1000000"
    out = finished_formation_run(tmp_path, 1_000_000, command)
    script = str(ROOT / "examples" / "train_cdc.py")
    trained = {"run": out.name, "out": str(out), "extended_from": None, "wall_seconds": 1.0}
    trained["command"] = [sys.executable, script, *command.split()[1:]]
    # Asked for the protocol's 1.5M, found a finished 1M run in the runs folder.
    record = compare.make_record(trained, "cdc", "formation", 10, 0, 1_500_000, [])
    assert record["frames"] == 1_000_000 and record["protocol_budget"] is False


def fake_run(directory: Path, frames: int) -> None:
    (directory / "checkpoints").mkdir(parents=True)
    (directory / "checkpoints" / "last.pt").write_bytes(b"checkpoint")
    (directory / "eval.json").write_text(json.dumps({"frames": frames}))


def test_extend_copies_a_finished_shorter_run_and_leaves_it_untouched(tmp_path):
    compare = load_compare()
    shorter, longer = tmp_path / "short", tmp_path / "long"
    fake_run(shorter, 2_500_000)
    assert compare._start_from_shorter_run(shorter, longer, 3_500_000) == "short"
    assert (longer / "checkpoints" / "last.pt").read_bytes() == b"checkpoint"
    assert not (longer / "eval.json").exists()
    assert (shorter / "eval.json").exists()


def test_an_interrupted_extension_still_names_its_shorter_run_when_resumed(tmp_path, monkeypatch):
    import subprocess

    import pytest

    compare = load_compare()
    fake_run(tmp_path / "cdc_line_N4_s1_f1500000", 1_500_000)
    commands = []

    def killed_at_first_then_finishes(command, **kwargs):
        commands.append(command)
        if len(commands) == 1:
            (tmp_path / "cdc_line_N4_s1" / "config.json").write_text("{}")
            raise subprocess.CalledProcessError(-9, command)
        (tmp_path / "cdc_line_N4_s1" / "eval.json").write_text(json.dumps({"frames": 2_500_000}))

    monkeypatch.setattr(compare.subprocess, "run", killed_at_first_then_finishes)
    train = lambda extend: compare.train_run(  # noqa: E731
        "cdc", "line", 4, 1, 2_500_000, tmp_path, [], extend=extend
    )
    with pytest.raises(compare.TrainerKilled, match="killed by signal 9"):
        train(extend=True)
    for extend in (True, False):  # resumed with or without --extend
        (tmp_path / "cdc_line_N4_s1" / "eval.json").unlink(missing_ok=True)
        trained = train(extend)
        assert "--resume" in commands[-1]
        assert trained["extended_from"] == "cdc_line_N4_s1_f1500000"
    assert not (tmp_path / "cdc_line_N4_s1_f1500000" / compare.EXTENDED_FROM).exists()


def test_a_resumed_run_records_the_command_that_started_it(tmp_path):
    compare = load_compare()
    compare.RESULTS = tmp_path / "results"
    started = "train_cdc.py --scenario formation --n-agents 10 --seed 0 --frames 1500000"
    started += " --no-progress-bar --out runs/compare/cdc_formation_N10_s0"
    out = finished_formation_run(tmp_path, 1_500_000, started)
    script = str(ROOT / "examples" / "train_cdc.py")
    resumed = [sys.executable, script, "--resume", "runs/compare/cdc_formation_N10_s0"]
    resumed += ["--frames", "1500000", "--no-progress-bar"]
    trained = {"run": out.name, "out": str(out), "command": resumed, "extended_from": None}
    trained["wall_seconds"] = 1.0
    record = compare.make_record(trained, "cdc", "formation", 10, 0, 1_500_000, [])
    assert record["command"].startswith("python examples/train_cdc.py --resume runs/compare/")
    assert record["started_with"] == f"python examples/{started}"
    fresh = [sys.executable, script, *started.split()[1:]]
    record = compare.make_record(
        {**trained, "command": fresh}, "cdc", "formation", 10, 0, 1_500_000, []
    )
    assert record["command"] == f"python examples/{started}" and "started_with" not in record


def test_extend_needs_a_finished_run_with_fewer_frames(tmp_path):
    compare = load_compare()
    fake_run(tmp_path / "done", 2_500_000)
    assert compare._start_from_shorter_run(tmp_path / "done", tmp_path / "a", 2_000_000) is None
    assert compare._start_from_shorter_run(tmp_path / "missing", tmp_path / "b", 3_000_000) is None
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_parallel_jobs_write_one_record_per_finished_run_and_report_failures(tmp_path, monkeypatch):
    import subprocess
    import threading

    compare = load_compare()
    compare.RESULTS, compare.RECORDS = tmp_path, tmp_path / "runs.jsonl"
    seen_threads, running, peak = [], [0], [0]
    lock = threading.Lock()
    release = threading.Barrier(2, timeout=10)

    def fake_run_one(variant, scenario, n_agents, seed, frames, runs_dir, extra, **options):
        with lock:
            running[0] += 1
            peak[0] = max(peak[0], running[0])
        seen_threads.append(options["threads"])
        if seed < 2:
            release.wait()  # the first two runs are in flight together
        with lock:
            running[0] -= 1
        if seed == 1:
            raise subprocess.CalledProcessError(3, ["train"])
        name = compare.run_name(variant, scenario, n_agents, seed, frames)
        return {"run": name, "primary_metric": "success", "metrics": {"success": 1.0}}

    monkeypatch.setattr(compare, "run_one", fake_run_one)
    monkeypatch.setattr(compare.os, "cpu_count", lambda: 8)
    pending = [("cdc", "formation", 4, seed, 2_500_000) for seed in range(3)]
    failed = compare.run_pending(pending, tmp_path, [], extend=False, jobs=2)
    assert failed == ["cdc_formation_N4_s1"]
    assert peak[0] == 2 and seen_threads == [4, 4, 4]
    lines = compare.RECORDS.read_text().splitlines()
    assert sorted(json.loads(line)["run"] for line in lines) == [
        "cdc_formation_N4_s0",
        "cdc_formation_N4_s2",
    ]


def test_jobs_must_be_positive(tmp_path):
    import pytest

    compare = load_compare()
    with pytest.raises(SystemExit, match="at least 1"):
        compare.run_pending([], tmp_path, [], extend=False, jobs=0)


def test_a_run_claimed_by_a_live_process_is_skipped_and_a_dead_ones_lock_taken_over(tmp_path):
    import os
    import socket
    import subprocess

    import pytest

    compare = load_compare()
    name = "cdc_formation_N4_s0"
    lock = tmp_path / f"{name}.lock"
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLD_CLAIM, str(ROOT / "benchmarks"), str(tmp_path), name],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "holding"
        with pytest.raises(compare.RunClaimed, match=f"being trained by .*pid {holder.pid}"):
            with compare.claim(tmp_path, name):
                pass
        assert lock.exists()
    finally:
        holder.kill()
        holder.wait()
    # Killed without releasing it: the kernel drops the lock, and the file it left is reused.
    assert lock.exists()
    with compare.claim(tmp_path, name):
        assert lock.read_text() == f"{socket.gethostname()} (pid {os.getpid()})"
        with pytest.raises(compare.RunClaimed):  # a second claim, even from this process
            with compare.claim(tmp_path, name):
                pass
    assert not lock.exists()


HOLD_CLAIM = """
import sys, time
sys.path.insert(0, sys.argv[1])
from pathlib import Path
import compare
with compare.claim(Path(sys.argv[2]), sys.argv[3]):
    print("holding", flush=True)
    time.sleep(60)
"""


def test_a_record_is_appended_once_and_a_bad_run_does_not_stop_the_grid(tmp_path, monkeypatch):
    import pytest

    compare = load_compare()
    compare.RESULTS, compare.RECORDS = tmp_path, tmp_path / "runs.jsonl"
    record = {"run": "cdc_formation_N4_s0", "primary_metric": "success", "metrics": {"success": 1}}
    assert compare.append_record(record) is True
    assert compare.append_record(record) is False
    assert len(compare.RECORDS.read_text().splitlines()) == 1

    def broken_for_seed_1(variant, scenario, n_agents, seed, *args, **kwargs):
        if seed == 1:
            raise FileNotFoundError("the trainer exited without writing eval.json")
        return {**record, "run": compare.run_name(variant, scenario, n_agents, seed)}

    monkeypatch.setattr(compare, "run_one", broken_for_seed_1)
    pending = [("cdc", "formation", 4, seed, 2_500_000) for seed in (1, 2)]
    assert compare.run_pending(pending, tmp_path / "runs", [], extend=False, jobs=1) == [
        "cdc_formation_N4_s1"
    ]
    assert compare.recorded() == {"cdc_formation_N4_s0", "cdc_formation_N4_s2"}
    with pytest.raises(FileNotFoundError, match="without writing"):
        compare.make_record(
            {"run": "x", "out": str(tmp_path / "empty"), "extended_from": None},
            *("cdc", "formation", 4, 0, 2_500_000, []),
        )


def test_an_interrupted_extension_leaves_no_run_that_passes_for_finished(tmp_path, monkeypatch):
    compare = load_compare()
    shorter, longer = tmp_path / "short", tmp_path / "long"
    fake_run(shorter, 2_500_000)
    real_rename = Path.rename

    def killed_before_renaming(self, target):
        raise KeyboardInterrupt  # the worst moment: everything copied, eval.json included

    monkeypatch.setattr(Path, "rename", killed_before_renaming)
    try:
        compare._start_from_shorter_run(shorter, longer, 3_500_000)
    except KeyboardInterrupt:
        pass
    assert not longer.exists()
    monkeypatch.setattr(Path, "rename", real_rename)
    assert compare._start_from_shorter_run(shorter, longer, 3_500_000) == "short"
    assert not (longer / "eval.json").exists() and not longer.with_name("long.partial").exists()


def test_a_grid_with_a_run_started_with_other_flags_is_refused_before_training(tmp_path):
    import pytest

    compare = load_compare()
    out = tmp_path / "cdc_formation_N4_s1"
    out.mkdir()
    (out / "config.json").write_text(json.dumps({"command": "train_cdc.py --lr-actor 0.1"}))
    pending = [("cdc", "formation", 4, seed, 2_500_000) for seed in (0, 1)]
    with pytest.raises(compare.FlagsDiffer, match="cdc_formation_N4_s1 was started as"):
        compare.check_pending_flags(pending, tmp_path, [])
    compare.check_pending_flags(pending[:1], tmp_path, [])


def test_a_run_recorded_by_another_process_is_not_recorded_twice(tmp_path, monkeypatch):
    compare = load_compare()
    compare.RESULTS, compare.RECORDS = tmp_path, tmp_path / "runs.jsonl"
    compare.RECORDS.write_text(json.dumps({"run": "cdc_formation_N4_s0"}) + "\n")

    def must_not_train(*args, **kwargs):
        raise AssertionError("trained a run that was already recorded")

    monkeypatch.setattr(compare, "run_one", must_not_train)
    pending = [("cdc", "formation", 4, 0, 2_500_000)]
    assert compare.run_pending(pending, tmp_path / "runs", [], extend=False, jobs=1) == []
    assert len(compare.RECORDS.read_text().splitlines()) == 1
    assert not (tmp_path / "runs" / "cdc_formation_N4_s0.lock").exists()


def test_every_variants_flags_parse_with_its_entry_point():
    from torchrl_cdc.training.cli import build_parser

    compare = load_compare()
    algorithms = {
        "train_cdc.py": ["cdc"],
        "train_baseline.py": ["maddpg", "ippo", "ippo_heat_kernel"],
    }
    for variant, (script, flags) in compare.VARIANTS.items():
        parser = build_parser(algorithms[script], description=variant)
        parser.parse_args([*flags, "--scenario", "formation"])


def test_extend_starts_from_the_longest_finished_shorter_run_of_any_budget(tmp_path):
    compare = load_compare()
    fake_run(tmp_path / "cdc_line_N4_s0_f1000000", 1_000_000)
    fake_run(tmp_path / "cdc_line_N4_s0_f1500000", 1_500_000)
    fake_run(tmp_path / "cdc_line_N4_s0_f3500000", 3_500_000)
    fake_run(tmp_path / "cdc_line_N4_s1_f2000000", 2_000_000)
    (tmp_path / "cdc_line_N4_s0_f2000000").mkdir()  # unfinished: no eval.json
    found = compare._longest_shorter_run(tmp_path, "cdc", "line", 4, 0, 2_500_000)
    assert found == tmp_path / "cdc_line_N4_s0_f1500000"
    assert compare._longest_shorter_run(tmp_path, "cdc", "line", 4, 2, 2_500_000) is None


def test_the_ippo_heat_kernel_grid_is_a_compare_variant(tmp_path):
    compare = load_compare()
    compare.RECORDS = tmp_path / "runs.jsonl"
    args = compare.parse_args(
        ["--algorithms", "ippo", "ippo-heat-kernel", "--scenarios", "formation"]
        + ["--n-agents", "4", "--frames", "500000"]
    )
    pending = compare.pending_runs(args)
    assert sorted(pending) == sorted(
        (variant, "formation", 4, seed, 500_000)
        for variant in ("ippo", "ippo-heat-kernel")
        for seed in (0, 1, 2)
    )


def test_ippo_with_and_without_the_heat_kernel_trains_through_compare(tmp_path):
    """What examples/ippo_heat_kernel.py's grid asserted, now that the grid is compare.py's."""
    import math
    import shutil

    import torch

    from torchrl_cdc.analysis import rollout_run
    from torchrl_cdc.training.checkpoint import load_checkpoint

    compare = load_compare()
    compare.RESULTS, compare.RECORDS = tmp_path / "results", tmp_path / "results" / "runs.jsonl"
    runs_dir = tmp_path / "runs"
    flags = ["--num-envs", "10", "--steps-per-batch", "30", "--eval-every", "300"]
    flags += ["--eval-episodes", "2", "--final-eval-episodes", "2", "--epochs", "1"]
    flags += ["--minibatch-size", "100", "--logger", "none"]
    records = {
        variant: compare.run_one(variant, "formation", 4, 0, 300, runs_dir, flags)
        for variant in ("ippo", "ippo-heat-kernel")
    }
    assert {r["algorithm"] for r in records.values()} == {"ippo", "ippo_heat_kernel"}
    for record in records.values():
        assert record["code_version"]["commit"]
        assert record["frames"] >= 300 and record["command"].startswith("python examples/")
        for stats in record["metrics"].values():
            assert math.isfinite(stats["mean"]) and math.isfinite(stats["std"])
        saved = compare.RESULTS / "runs" / record["run"]
        assert (saved / "eval.json").is_file() and (saved / "curves.csv").is_file()
        # The results copy carries the best policy's weights alone, and acts without the run.
        copied = load_checkpoint(saved / "checkpoints" / "best.pt")
        best = load_checkpoint(runs_dir / record["run"] / "checkpoints" / "best.pt")
        assert set(copied) == {"policy", "frames_done"}
        for key, value in best["policy"].items():
            torch.testing.assert_close(copied["policy"][key], value)
    # A finished run is reused, not trained again.
    heat_run = runs_dir / records["ippo-heat-kernel"]["run"]
    finished = (heat_run / "eval.json").stat().st_mtime_ns
    again = compare.run_one("ippo-heat-kernel", "formation", 4, 0, 300, runs_dir, flags)
    assert (heat_run / "eval.json").stat().st_mtime_ns == finished
    assert {**again, "wall_seconds": 0} == {**records["ippo-heat-kernel"], "wall_seconds": 0}
    # The analysis tools read the heat kernel of the IPPO agent too.
    rollout, loaded = rollout_run(heat_run, episodes=2, max_steps=3)
    assert loaded.algorithm == "ippo_heat_kernel"
    assert rollout.heat_kernel.shape == (2, 3, 4, 4)
    assert torch.isfinite(rollout.heat_kernel).all()
    # ... and act the same from the results copy once the runs folder is gone.
    shutil.rmtree(runs_dir)
    from_copy, _ = rollout_run(compare.RESULTS / "runs" / heat_run.name, episodes=2, max_steps=3)
    torch.testing.assert_close(from_copy.heat_kernel, rollout.heat_kernel)


def test_a_run_started_with_other_flags_is_neither_reused_nor_resumed(tmp_path):
    import pytest

    compare = load_compare()
    out = tmp_path / "cdc_formation_N4_s0"
    out.mkdir()
    started = "train_cdc.py --scenario formation --seed 0 --frames 1500000 --no-progress-bar"
    started += " --lr-actor 0.001 --out runs/compare/cdc_formation_N4_s0_f1500000"
    (out / "config.json").write_text(json.dumps({"command": started}))
    python, script = "python", str(ROOT / "examples" / "train_cdc.py")
    same = [python, script, "--scenario", "formation", "--seed", "0", "--frames", "2500000"]
    same += ["--no-progress-bar", "--lr-actor", "0.001"]
    compare._check_same_flags(out, same)  # another budget and --out: a continuation
    with pytest.raises(compare.FlagsDiffer, match="--lr-actor 0.0003"):
        compare._check_same_flags(out, [*same[:-1], "0.0003"])
    with pytest.raises(compare.FlagsDiffer, match="another --runs-dir"):
        compare._check_same_flags(out, same[:-2])
    compare._check_same_flags(tmp_path / "new_run", same[:-2])  # nothing started there yet


# Read only by the heat kernel: a run under another weighting trains the same whatever they are.
HEAT_KERNEL_FIELDS = {"time_step", "delta", "fixed_time"}
TASK_FIELDS = ("steps_per_batch", "num_envs", "continuous_actions", "scenario_kwargs")


def committed_cdc_runs() -> list[tuple[str, Path]]:
    """``(variant that reruns it, run directory)`` for every committed CDC record: those in
    ``runs.jsonl`` by the variant their ``reproduce`` command names, the archived ones the
    screen reads by the variant it reads them as."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    spec = importlib.util.spec_from_file_location("screen", ROOT / "benchmarks" / "screen.py")
    screen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(screen)
    results = ROOT / "benchmarks" / "results"
    runs = []
    for record in screen.compare.load_records():
        if record["algorithm"] == "cdc":
            variant = re.search(r"--algorithms (\S+)", record["reproduce"]).group(1)
            runs.append((variant, results / "runs" / record["run"]))
    for variant, (folder, archived_variant) in screen.ARCHIVED.items():
        lines = folder.with_suffix(".jsonl").read_text().splitlines()
        for record in map(json.loads, filter(str.strip, lines)):
            if record["variant"] == archived_variant:
                runs.append((variant, folder / record["run"]))
    return runs


def test_every_committed_cdc_run_is_rerun_by_the_variant_named_for_it():
    """A variant renamed, or a default changed, leaves no record whose command trains
    something else today."""
    from torchrl_cdc.algorithms import ALGORITHMS
    from torchrl_cdc.training.cli import configs_from_flags
    from torchrl_cdc.training.run_loader import load_run_configs

    compare = load_compare()
    runs = committed_cdc_runs()
    assert runs
    for variant, run_dir in runs:
        assert variant in compare.VARIANTS, f"{run_dir.name}: no variant {variant!r}"
        _, trained_task, trained, _ = load_run_configs(run_dir)
        _, task, config = configs_from_flags(["cdc"], compare.VARIANTS[variant][1])
        task = task.with_recipe_defaults(ALGORITHMS["cdc"].recipe_cls.train_defaults)
        ignored = HEAT_KERNEL_FIELDS if trained.weighting not in ("heat", "heat_fixed") else set()
        expected = {k: v for k, v in trained.to_dict().items() if k not in ignored}
        actual = {k: v for k, v in config.to_dict().items() if k not in ignored}
        assert actual == expected, f"{run_dir.name}: {variant} trains another configuration"
        for field in TASK_FIELDS:
            assert getattr(task, field) == getattr(trained_task, field), (run_dir.name, field)


def test_a_run_recorded_with_other_flags_after_the_dashes_is_not_taken_as_done(tmp_path):
    import pytest

    compare = load_compare()
    compare.RECORDS = tmp_path / "runs.jsonl"
    grid = ["--algorithms", "cdc", "--scenarios", "formation", "--seeds", "0"]
    plain = "python benchmarks/compare.py --algorithms cdc --scenarios formation --seeds 0"
    record = {"run": "cdc_formation_N4_s0", "reproduce": plain}
    compare.RECORDS.write_text(json.dumps(record) + "\n")
    assert compare.pending_runs(compare.parse_args(grid)) == []
    with pytest.raises(SystemExit, match="recorded as trained with no flags after --"):
        compare.pending_runs(compare.parse_args([*grid, "--", "--lr-actor", "3e-4"]))
    record["reproduce"] = plain + " -- --lr-actor 3e-4"
    compare.RECORDS.write_text(json.dumps(record) + "\n")
    assert compare.pending_runs(compare.parse_args([*grid, "--", "--lr-actor", "3e-4"])) == []
    with pytest.raises(SystemExit, match="with --lr-actor 3e-4 after --, not none"):
        compare.pending_runs(compare.parse_args(grid))


def test_grid_sizes_and_budgets_must_be_positive_and_the_runs_dir_a_folder(tmp_path, capsys):
    import pytest

    compare = load_compare()
    for flags in (["--frames", "0"], ["--frames", "-5"], ["--n-agents", "0"]):
        with pytest.raises(SystemExit):
            compare.parse_args(["--scenarios", "formation", *flags])
        assert "must be at least 1" in capsys.readouterr().err
    (tmp_path / "file").write_text("")
    with pytest.raises(SystemExit):
        compare.parse_args(["--runs-dir", str(tmp_path / "file")])
    assert "is a file, not a folder" in capsys.readouterr().err


def test_flags_after_the_dashes_may_not_override_what_names_and_records_a_run(capsys):
    import pytest

    compare = load_compare()
    grid = ["--algorithms", "cdc-softmax", "--scenarios", "formation", "--seeds", "0"]
    for flags, named in (
        (["--seed", "3"], "--seed"),
        (["--n-agents=8"], "--n-agents"),
        (["--frames", "1000", "--out", "elsewhere"], "--frames, --out"),
        (["--weighting", "mean"], "--weighting"),  # cdc-softmax's own flag
    ):
        with pytest.raises(SystemExit):
            compare.parse_args([*grid, "--", *flags])
        assert f"{named} after -- would override" in capsys.readouterr().err
    assert compare.parse_args([*grid, "--", "--lr-actor", "3e-4"]).extra == ["--lr-actor", "3e-4"]
    # A boolean variant flag turned back off (cdc-directed is --directed-messages).
    with pytest.raises(SystemExit):
        compare.parse_args([*grid[:1], "cdc-directed", *grid[2:], "--", "--no-directed-messages"])
    assert "--no-directed-messages after -- would override" in capsys.readouterr().err


def test_a_runs_folder_linked_into_the_checkout_is_recorded_relative(tmp_path, monkeypatch):
    compare = load_compare()
    repo, elsewhere = tmp_path / "repo", tmp_path / "elsewhere"
    elsewhere.mkdir()
    (repo / "runs").mkdir(parents=True)
    (repo / "runs" / "persist").symlink_to(elsewhere)
    monkeypatch.setattr(compare, "ROOT", repo)
    monkeypatch.setattr(sys.modules["common"], "ROOT", repo)
    monkeypatch.setattr(compare, "recorded", lambda: set())
    monkeypatch.chdir(repo)
    given = {}

    def fake_run_pending(pending, runs_dir, extra, extend, jobs):
        given["runs_dir"] = runs_dir
        return []

    monkeypatch.setattr(compare, "run_pending", fake_run_pending)
    argv = ["compare.py", "--algorithms", "cdc", "--scenarios", "formation", "--seeds", "0"]
    monkeypatch.setattr(sys, "argv", [*argv, "--runs-dir", "runs/persist"])
    compare.main()
    out = given["runs_dir"] / "cdc_formation_N4_s0"
    assert compare.repository_path(out) == "runs/persist/cdc_formation_N4_s0"


def test_recorded_runs_collected_without_their_policy_get_it_from_the_same_run(tmp_path):
    import torch

    from torchrl_cdc.training.checkpoint import load_checkpoint, save_checkpoint

    compare = load_compare()
    compare.RESULTS, compare.RECORDS = tmp_path / "results", tmp_path / "results" / "runs.jsonl"
    runs_dir = tmp_path / "runs"
    records = []
    for name, run_metrics in (("same", {"success": 1.0}), ("retrained", {"success": 0.5})):
        (compare.RESULTS / "runs" / name).mkdir(parents=True)
        (runs_dir / name / "checkpoints").mkdir(parents=True)
        (runs_dir / name / "eval.json").write_text(json.dumps({"metrics": run_metrics}))
        state = {"policy": {"weight": torch.ones(2)}, "recipe": {}, "frames_done": 7}
        save_checkpoint(runs_dir / name / "checkpoints" / "best.pt", state)
        records.append({"run": name, "metrics": {"success": 1.0}})
    compare.RECORDS.write_text("".join(json.dumps(r) + "\n" for r in records))

    assert compare.save_missing_policies(runs_dir) == ["same"]
    state = load_checkpoint(compare.RESULTS / "runs" / "same" / "checkpoints" / "best.pt")
    assert set(state) == {"policy", "frames_done"} and state["frames_done"] == 7
    assert not (compare.RESULTS / "runs" / "retrained" / "checkpoints").exists()
    assert compare.save_missing_policies(runs_dir) == []  # nothing left to save


def test_a_results_folder_of_ones_own_reruns_committed_rows_and_leaves_them_as_they_are(tmp_path):
    import os
    import subprocess

    def run(script: str, *flags: str, results: Path | None = None):
        env = {key: value for key, value in os.environ.items() if key != "TORCHRL_CDC_RESULTS"}
        if results is not None:
            env["TORCHRL_CDC_RESULTS"] = str(results)
        command = [sys.executable, f"benchmarks/{script}", *flags]
        return subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True)

    row = ["--algorithms", "cdc", "--scenarios", "formation", "--n-agents", "4", "--seeds", "0"]
    committed = run("compare.py", *row, "--dry-run")
    assert committed.returncode == 0 and committed.stdout.startswith("0 pending runs")
    own = run("compare.py", *row, "--dry-run", results=tmp_path / "mine")
    assert own.returncode == 0, own.stderr
    assert own.stdout.splitlines()[:2] == ["1 pending runs", "  cdc_formation_N4_s0"]

    page = ROOT / "benchmarks" / "results" / "README.md"
    before = page.read_bytes()
    report = run("report.py", results=tmp_path / "mine")
    assert report.returncode == 0, report.stderr
    assert "from 0 runs" in report.stdout and (tmp_path / "mine" / "README.md").is_file()
    assert page.read_bytes() == before

    (tmp_path / "a_file").write_text("")
    refused = run("compare.py", *row, "--dry-run", results=tmp_path / "a_file")
    assert refused.returncode != 0 and "is a file, not a folder" in refused.stderr


def test_a_damaged_records_file_is_named_with_its_line(tmp_path):
    import pytest

    compare = load_compare()
    compare.RECORDS = tmp_path / "runs.jsonl"
    good = json.dumps({"run": "cdc_formation_N4_s0"})
    for damaged, message in (
        ('{"run": "cdc_line', "line 3 is not a JSON record"),
        ('{"variant": "cdc"}', "line 3 is not a run's record"),
    ):
        compare.RECORDS.write_text(f"{good}\n\n{damaged}\n")
        # A ValueError: inside a grid's worker it is that run's failure, not the driver's exit.
        with pytest.raises(compare.DamagedRecords, match=f"runs.jsonl {message}"):
            compare.load_records()
        with pytest.raises(compare.DamagedRecords, match=f"runs.jsonl {message}"):
            compare.append_record({"run": "cdc_formation_N4_s1"})
        assert compare.RECORDS.read_text() == f"{good}\n\n{damaged}\n"  # nothing appended
