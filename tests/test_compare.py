"""benchmarks/compare.py: run names by budget, and continuing a finished shorter run."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def load_compare():
    spec = importlib.util.spec_from_file_location("compare", ROOT / "benchmarks" / "compare.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_a_non_protocol_budget_is_part_of_the_run_name():
    compare = load_compare()
    assert compare.run_name("cdc", "formation", 4, 0) == "cdc_formation_N4_s0"
    assert compare.run_name("cdc", "formation", 4, 0, 2_500_000) == "cdc_formation_N4_s0"
    assert compare.run_name("cdc", "formation", 10, 1, 1_500_000) == "cdc_formation_N10_s1"
    assert compare.run_name("cdc", "formation", 4, 0, 3_500_000) == "cdc_formation_N4_s0_f3500000"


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


def test_extend_needs_a_finished_run_with_fewer_frames(tmp_path):
    compare = load_compare()
    fake_run(tmp_path / "done", 2_500_000)
    assert compare._start_from_shorter_run(tmp_path / "done", tmp_path / "a", 2_000_000) is None
    assert compare._start_from_shorter_run(tmp_path / "missing", tmp_path / "b", 3_000_000) is None
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
