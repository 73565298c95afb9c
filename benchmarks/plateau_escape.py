"""When each run leaves a task's reward plateau: the first greedy evaluation above a threshold.

On Formation every method first settles near reward −17 (the agents gather but do not spread
onto the ring); success comes only after a run leaves that plateau, and at a fixed budget the
frame where it leaves decides most of the final score. This lists that frame per run, grouped
by variant, from the committed ``curves.csv`` of each record in ``runs.jsonl``:

    python benchmarks/plateau_escape.py --scenario formation --n-agents 4 --threshold -12

Runs that continue another (``extended_from``) repeat its early curve and are left out; a run
that never crosses the threshold is listed with ``null``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import RECORDS, RESULTS, eval_curve, read_records, write_result  # noqa: E402

# Formation N = 4's plateau (about -17): a greedy reward above this has left it.
PLATEAU_REWARD = -12.0


def escape_frame(curves_csv: Path, threshold: float) -> int | None:
    """The first evaluation whose greedy reward is above ``threshold``, or None."""
    curve = eval_curve(curves_csv)
    return next((frames for frames, reward in curve.items() if reward > threshold), None)


def escape_frames(
    records: list[dict], runs_dir: Path, scenario: str, n_agents: int, threshold: float
) -> dict[str, dict]:
    by_variant: dict[str, dict[int, int | None]] = defaultdict(dict)
    for record in records:
        if (record["scenario"], record["n_agents"]) != (scenario, n_agents):
            continue
        if record.get("extended_from"):
            continue
        curves = runs_dir / record["run"] / "curves.csv"
        if not curves.exists():
            raise FileNotFoundError(f"{record['run']} has a record but no committed {curves}")
        by_variant[record["variant"]][record["seed"]] = escape_frame(curves, threshold)
    summary = {}
    for variant, seeds in sorted(by_variant.items()):
        crossed = [frame for frame in seeds.values() if frame is not None]
        summary[variant] = {
            "frames_by_seed": {str(seed): seeds[seed] for seed in sorted(seeds)},
            "crossed": f"{len(crossed)}/{len(seeds)}",
            "median_of_crossed": statistics.median(crossed) if crossed else None,
        }
    return summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="formation")
    parser.add_argument("--n-agents", type=int, default=4)
    parser.add_argument(
        "--threshold", type=float, default=PLATEAU_REWARD, help="greedy reward to beat"
    )
    args = parser.parse_args()
    summary = escape_frames(
        read_records(RECORDS), RESULTS / "runs", args.scenario, args.n_agents, args.threshold
    )
    if not summary:
        raise SystemExit(f"no records for {args.scenario} with {args.n_agents} agents")
    name = f"plateau_escape_{args.scenario}_N{args.n_agents}.json"
    path = write_result(name, {"threshold": args.threshold, "variants": summary})
    for variant, row in summary.items():
        print(f"{variant:24s} {row['crossed']:>5s} crossed  {row['frames_by_seed']}")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
