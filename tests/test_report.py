"""benchmarks/report.py: the Table-1 layout from run records."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def load_report(results: Path):
    spec = importlib.util.spec_from_file_location("report", ROOT / "benchmarks" / "report.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.RESULTS, module.RECORDS = results, results / "runs.jsonl"
    return module


def record(variant: str, seed: int, success: float, frames: int = 2_500_000, **extra) -> dict:
    return {
        "run": f"{variant}_formation_N4_s{seed}",
        "variant": variant,
        "scenario": "formation",
        "n_agents": 4,
        "seed": seed,
        "frames": frames,
        "code_version": {"commit": "0123456789abcdef"},
        "metrics": {"reward": {"mean": -5.0 - seed}, "success": {"mean": success}},
        "command": "python examples/train_cdc.py --seed 0",
        **extra,
    }


def test_rows_by_variant_and_budget(tmp_path):
    report = load_report(tmp_path)
    records = [
        record("cdc", 0, 0.2),
        record("cdc", 1, 0.4),
        record("maddpg", 0, 0.0),
        record(
            "cdc",
            1,
            0.9,
            frames=3_500_000,
            protocol_budget=False,
            reproduce="python benchmarks/compare.py --frames 3500000 --extend",
        ),
    ]
    (tmp_path / "runs.jsonl").write_text("\n".join(json.dumps(r) for r in records) + "\n")
    report.main()
    lines = (tmp_path / "README.md").read_text().splitlines()
    rows = {line.split(" | ")[0]: line for line in lines if line.startswith("| ")}
    assert "| 2 | 2,500,000 | -5.50 ± 0.50 | – | 0.30 ± 0.10 |" in rows["| cdc"]
    assert rows["| maddpg"].endswith("| -5.00 | – | 0.00 |")  # one seed: no spread
    assert "| 1 | 3,500,000 | -6.00 | – | 0.90 |" in rows["| cdc (3,500,000 frames)"]
    commands = "\n".join(lines)
    assert "compare.py --algorithms maddpg --scenarios formation --n-agents 4 --seeds 0" in commands
    assert "compare.py --frames 3500000 --extend" in commands
