"""Does a change leave learning unchanged? One run with it against the same seed without it.

Reads the evaluation curves (greedy reward every 100k frames) of committed runs in
``benchmarks/results/runs/`` up to ``--frames`` and compares the candidate with the reference
run of the same seed, measured against seed noise, i.e. how far the reference runs of
different seeds lie from each other:

* the gap of a pair of runs is the mean over the shared evaluation frames of the absolute
  difference of their eval rewards;
* the change is within seed noise if the candidate's gap to its same-seed reference is no
  larger than the largest gap between two reference seeds.

Writes ``benchmarks/results/<--output>``.

    python benchmarks/learning_unchanged.py --candidate cdc-bfloat16_formation_N4_s0_f1000000 \\
        --reference cdc_formation_N4_s0 cdc_formation_N4_s1 cdc_formation_N4_s2 \\
        --frames 1000000 --output precision_learning.json
"""

from __future__ import annotations

import argparse
import itertools
import re
import statistics
import sys
from pathlib import Path

from torchrl_cdc.training.cli import positive_int

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import RESULTS, eval_curve, result_file, write_result  # noqa: E402


def committed_curve(run: str, frames: int, runs_dir: Path = RESULTS / "runs") -> dict[int, float]:
    """``{frame: eval reward}`` of a committed run, up to ``frames``."""
    path = runs_dir / run / "curves.csv"
    if not path.is_file():
        raise FileNotFoundError(f"no committed curves for run {run!r} ({path} is missing)")
    return {step: reward for step, reward in eval_curve(path).items() if step <= frames}


def gap(first: dict[int, float], second: dict[int, float]) -> float:
    shared = sorted(first.keys() & second.keys())
    if not shared:
        raise ValueError("the two runs share no evaluation frame")
    return statistics.fmean(abs(first[f] - second[f]) for f in shared)


def seed_of(run: str) -> int:
    """The seed in a run's name (``cdc_formation_N4_s0``, ``..._s0_f1000000``)."""
    found = re.search(r"_s(\d+)(?:_f\d+)?$", run)
    if found is None:
        raise ValueError(f"{run!r} is not a grid run's name (<variant>_<task>_N<n>_s<seed>)")
    return int(found.group(1))


def _rounded(value: float | None) -> float | None:
    """3 decimals; a frame a reference did not evaluate stays missing (JSON null, not NaN)."""
    return None if value is None else round(value, 3)


def compare(candidate: str, references: list[str], frames: int, runs_dir: Path) -> dict:
    if len(references) < 2:
        raise ValueError("seed noise needs at least two reference runs")
    same_seed = references[0]
    if seed_of(same_seed) != seed_of(candidate):
        raise ValueError(
            f"the first reference, {same_seed}, is not of {candidate}'s seed "
            f"({seed_of(same_seed)} against {seed_of(candidate)}): the change would be measured "
            "with another seed's noise in it"
        )
    curves = {run: committed_curve(run, frames, runs_dir) for run in [candidate, *references]}
    seed_gaps = {
        f"{a} vs {b}": gap(curves[a], curves[b]) for a, b in itertools.combinations(references, 2)
    }
    change_gap = gap(curves[candidate], curves[same_seed])
    shared = sorted(curves[candidate].keys() & curves[same_seed].keys())
    return {
        "candidate": candidate,
        "same_seed_reference": same_seed,
        "references": references,
        "frames": frames,
        "eval_reward": {
            str(f): {run: _rounded(curves[run].get(f)) for run in curves} for f in shared
        },
        "gap_to_same_seed_reference": round(change_gap, 3),
        "gaps_between_reference_seeds": {k: round(v, 3) for k, v in seed_gaps.items()},
        "within_seed_noise": change_gap <= max(seed_gaps.values()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--candidate", required=True, help="committed run with the change")
    parser.add_argument(
        "--reference", nargs="+", required=True, help="runs without it; the first has its seed"
    )
    parser.add_argument("--frames", type=positive_int, default=1_000_000)
    parser.add_argument("--output", type=result_file, default="learning_unchanged.json")
    args = parser.parse_args()
    try:
        result = compare(args.candidate, args.reference, args.frames, RESULTS / "runs")
    except (ValueError, FileNotFoundError) as error:
        parser.error(str(error))
    path = write_result(args.output, result)
    verdict = "within" if result["within_seed_noise"] else "outside"
    print(
        f"{args.candidate}: mean |eval gap| to {result['same_seed_reference']} "
        f"{result['gap_to_same_seed_reference']:.2f}; between reference seeds "
        f"{result['gaps_between_reference_seeds']}: {verdict} seed noise; wrote {path}"
    )


if __name__ == "__main__":
    main()
