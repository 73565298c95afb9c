"""benchmarks/screen.py: reading each candidate's curves at the screen's frames."""

from __future__ import annotations

from pathlib import Path

import pytest
from scripts import load_script

ROOT = Path(__file__).resolve().parents[1]


def load_screen():
    return load_script("benchmarks/screen.py")


def write_curves(path: Path, rewards: dict[int, float]) -> Path:
    path.mkdir(parents=True)
    lines = ["phase,frames,train/fps,eval/reward"]
    for frames, reward in rewards.items():
        lines += [f"train,{frames},100.0,", f"eval,{frames},,{reward}"]
    (path / "curves.csv").write_text("\n".join(lines) + "\n")
    return path


def test_screen_rows_read_rewards_and_escape_per_seed(tmp_path):
    screen = load_screen()
    fast = write_curves(tmp_path / "a", {500_000: -20.0, 1_000_000: -10.0, 1_500_000: -5.0})
    slow = write_curves(tmp_path / "b", {1_000_000: -19.0, 1_500_000: -15.0})
    stopped = write_curves(tmp_path / "c", {1_000_000: -18.0})
    record = {"variant": "cdc", "scenario": "formation", "n_agents": 4, "frames": 1_500_000}
    records = [
        ({**record, "seed": 1}, slow),
        ({**record, "seed": 0}, fast),
        ({**record, "seed": 2}, stopped),  # not a screen seed
        ({**record, "variant": "cdc-discrete", "seed": 0, "extended_from": "x"}, fast),
        ({**record, "variant": "cdc-mean", "seed": 0, "frames": 300_000}, fast),  # a probe
    ]
    rows = screen.screen_rows(records, (0, 1))
    assert len(rows) == 1
    row = rows[0]
    assert row["seeds"] == [0, 1]
    assert row["reward_at_1000000"] == [-10.0, -19.0]
    assert row["reward_at_1500000"] == [-5.0, -15.0]
    assert row["escape_frames"] == [1_000_000, None]
    table = screen.markdown(rows)
    assert "-14.50 (-10.0, -19.0)" in table and "1.0M, never" in table
    (not_run,) = [
        line for line in table.splitlines() if line.startswith("Not run yet on formation")
    ]
    assert "`cdc-discrete`" in not_run  # listed as not run


def test_screen_report_names_the_seeds_it_shows_and_refuses_run_options_without_run(
    tmp_path, monkeypatch, capsys
):
    screen = load_screen()
    fast = write_curves(tmp_path / "a", {1_000_000: -10.0, 1_500_000: -5.0})
    record = {"variant": "cdc", "scenario": "formation", "n_agents": 4, "seed": 2}
    rows = screen.screen_rows([({**record, "frames": 1_500_000}, fast)], (2,))
    assert "Seeds [2]; each" in screen.markdown(rows, (2,))

    def reached_the_report():
        raise AssertionError("the report was rewritten")

    monkeypatch.setattr(screen, "screen_records", reached_the_report)
    for flags in (["--candidates", "cdc"], ["--jobs", "2"]):
        monkeypatch.setattr("sys.argv", ["screen.py", *flags])
        with pytest.raises(SystemExit):
            screen.main()
        assert "chooses what --run trains; add --run" in capsys.readouterr().err


def test_a_run_of_another_size_or_a_short_probe_is_not_the_screens(tmp_path, monkeypatch):
    screen = load_screen()
    monkeypatch.setattr(screen.compare, "recorded", set)
    record = {"scenario": "line", "seed": 0}
    records = [
        ({**record, "variant": "cdc-deep-phis", "n_agents": 10, "frames": 1_500_000}, tmp_path),
        ({**record, "variant": "cdc-tanh-q-head", "n_agents": 4, "frames": 300_000}, tmp_path),
        ({**record, "variant": "cdc-discrete", "n_agents": 4, "frames": 1_500_000}, tmp_path),
        ({**record, "variant": "cdc-relu-q-head", "n_agents": 4, "frames": 2_500_000}, tmp_path),
    ]
    candidates = ["cdc-deep-phis", "cdc-tanh-q-head", "cdc-discrete", "cdc-relu-q-head"]
    pending = screen.pending_runs(candidates, ["line"], [0], records)
    assert pending == [
        ("cdc-deep-phis", "line", 4, 0, 1_500_000),
        ("cdc-tanh-q-head", "line", 4, 0, 1_500_000),
    ]
