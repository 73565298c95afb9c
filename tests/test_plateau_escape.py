"""benchmarks/plateau_escape.py: the first greedy evaluation above the threshold, per run."""

from __future__ import annotations

import csv
from pathlib import Path

from scripts import load_script

ROOT = Path(__file__).resolve().parents[1]


def load_plateau_escape():
    return load_script("benchmarks/plateau_escape.py")


def write_curves(path: Path, evals: list[tuple[int, float]], column: str = "eval/reward") -> None:
    path.mkdir(parents=True)
    with (path / "curves.csv").open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=["phase", "frames", "train/fps", column])
        writer.writeheader()
        for frames, value in evals:
            # Training rows must not count, only greedy evaluations do: each carries a value
            # (1.0) above every reward threshold and success level, just before the evaluation.
            writer.writerow({"phase": "train", "frames": frames - 1, "train/fps": 1, column: 1.0})
            writer.writerow({"phase": "eval", "frames": frames, column: value})


def record(variant: str, seed: int, **extra) -> dict:
    run = f"{variant}_formation_N4_s{seed}"
    return {
        "run": run,
        "variant": variant,
        "scenario": "formation",
        "n_agents": 4,
        "seed": seed,
        **extra,
    }


def test_escape_frames_per_variant(tmp_path):
    script = load_plateau_escape()
    write_curves(tmp_path / "cdc_formation_N4_s0", [(100, -17.0), (200, -11.0), (300, -16.0)])
    write_curves(tmp_path / "cdc_formation_N4_s1", [(100, -12.0), (200, -13.0)])
    write_curves(tmp_path / "cdc_formation_N4_s2", [(100, -9.0)])
    records = [
        record("cdc", 0),
        record("cdc", 1),
        record("cdc", 2),
        record("cdc", 2, run="cdc_formation_N4_s2_f3500000", extended_from="cdc_formation_N4_s2"),
        {**record("cdc", 0), "scenario": "line"},
    ]
    summary = script.escape_frames(records, tmp_path, "formation", 4, threshold=-12.0)
    assert summary == {
        "cdc": {
            "frames_by_seed": {"0": 200, "1": None, "2": 100},
            "crossed": "2/3",
            "median_of_crossed": 150.0,
        }
    }
