"""End-to-end CDC training throughput (frames/s) on Formation with the paper's schedule.

Runs the real trainer (collector, replay buffer, one update of 1024 per 100 frames, soft
target updates) for a short budget after a small warm-up, for each team size, several times,
and writes the medians to ``benchmarks/results/train_throughput.json``.

    python benchmarks/train_throughput.py [--n-agents 4 10] [--frames 30000] [--repeats 3]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import write_result  # noqa: E402

from torchrl_cdc.algorithms import CDCConfig, CDCRecipe, OffPolicySchedule  # noqa: E402
from torchrl_cdc.training import TrainConfig, Trainer  # noqa: E402

TARGET_FPS_N4 = 2_500


def measure(n_agents: int, frames: int, device: str, scenario: str, weighting: str) -> float:
    config = TrainConfig(
        scenario=scenario,
        n_agents=n_agents,
        frames=frames,
        eval_every=10 * frames,
        eval_episodes=2,
        final_eval_episodes=2,
        logger="none",
        save_buffer=False,
        progress_bar=False,
        device=device,
    )
    algo = CDCConfig(weighting=weighting, schedule=OffPolicySchedule(warmup_frames=2_000))
    with tempfile.TemporaryDirectory() as out:
        trainer = Trainer(
            config,
            lambda env: CDCRecipe(env, algo, device=device),
            out,
            algorithm="cdc",
            algorithm_config=algo.to_dict(),
        )
        report = trainer.train()
    return report["frames_per_second"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--n-agents", type=int, nargs="+", default=[4, 10])
    parser.add_argument("--frames", type=int, default=30_000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--scenario", default="formation")
    parser.add_argument("--weighting", default="heat")
    parser.add_argument("--output", default="train_throughput.json")
    args = parser.parse_args()
    rows = {}
    for n_agents in args.n_agents:
        runs = [
            measure(n_agents, args.frames, args.device, args.scenario, args.weighting)
            for _ in range(args.repeats)
        ]
        rows[f"N={n_agents}"] = {
            "n_agents": n_agents,
            "median_frames_per_second": statistics.median(runs),
            "runs_frames_per_second": runs,
            "paper_budget_minutes_at_median": round(2_500_000 / statistics.median(runs) / 60, 1),
        }
        print(f"N={n_agents:>2}: median {statistics.median(runs):8.1f} frames/s  runs {runs}")
    path = write_result(
        args.output,
        {
            "scenario": args.scenario,
            "weighting": args.weighting,
            "frames_per_run": args.frames,
            "warmup_frames": 2_000,
            "schedule": "batch 1024, one update per 100 frames, 100 envs x 10 steps per batch",
            "target_frames_per_second_N4": TARGET_FPS_N4,
            "results": rows,
        },
    )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
