"""End-to-end CDC training throughput (frames/s) on Formation with the paper's schedule.

Runs the real trainer (collector, replay buffer, one update of 1024 per 100 frames, soft
target updates; CDC trains by default with four of 512, ``CDC_SCHEDULE``, but the throughput
targets are on the paper's schedule, so both algorithms get it explicitly here) for a short
budget after a small warm-up, for each team size, several times,
and writes the medians to ``benchmarks/results/train_throughput.json``. Both CDC and its
in-run reference, MADDPG, collect as CDC's training does by default (``CDCRecipe.train_defaults``:
100 envs x 1 step between updates) unless ``--steps-per-batch`` says otherwise. The headline is
CDC at the first of ``--precisions`` (float32, the default); each further precision (e.g.
``bfloat16``: updates under autocast, ``TrainConfig.precision``) is measured interleaved with it
and recorded with its ratio to the headline.

    python benchmarks/train_throughput.py [--n-agents 4 10] [--frames 30000] [--repeats 3]
        [--precisions float32 bfloat16]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import default_frames, result_file, write_result  # noqa: E402

from torchrl_cdc.algorithms import (  # noqa: E402
    CDCConfig,
    CDCRecipe,
    MADDPGConfig,
    MADDPGRecipe,
    OffPolicySchedule,
)
from torchrl_cdc.training import TrainConfig, Trainer  # noqa: E402
from torchrl_cdc.training.cli import positive_int  # noqa: E402
from torchrl_cdc.training.config import PRECISIONS  # noqa: E402

TARGET_FPS = {4: 2_500, 10: 1_000}
NUM_ENVS = 100


def measure(
    n_agents: int,
    frames: int,
    device: str,
    scenario: str,
    weighting: str,
    steps_per_batch: int,
    algorithm: str = "cdc",
    precision: str = "float32",
) -> float:
    config = TrainConfig(
        scenario=scenario,
        n_agents=n_agents,
        frames=frames,
        num_envs=NUM_ENVS,
        steps_per_batch=steps_per_batch,
        eval_every=10 * frames,
        eval_episodes=2,
        final_eval_episodes=2,
        logger="none",
        save_buffer=False,
        progress_bar=False,
        device=device,
        precision=precision,
    )
    schedule = OffPolicySchedule(warmup_frames=2_000)  # the paper's batch and update rate
    if algorithm == "cdc":
        algo, recipe_cls = CDCConfig(weighting=weighting, schedule=schedule), CDCRecipe
    else:
        algo, recipe_cls = MADDPGConfig(schedule=schedule), MADDPGRecipe
    with tempfile.TemporaryDirectory() as out:
        trainer = Trainer(
            config,
            lambda env: recipe_cls(env, algo, device=device),
            out,
            algorithm=algorithm,
            algorithm_config=algo.to_dict(),
        )
        report = trainer.train()
    return report["frames_per_second"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--n-agents", type=positive_int, nargs="+", default=[4, 10])
    parser.add_argument("--frames", type=positive_int, default=30_000)
    parser.add_argument("--repeats", type=positive_int, default=3)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--scenario", default="formation")
    parser.add_argument("--weighting", default="heat")
    parser.add_argument(
        "--steps-per-batch", type=positive_int, default=CDCRecipe.train_defaults["steps_per_batch"]
    )
    parser.add_argument("--precisions", nargs="+", choices=PRECISIONS, default=["float32"])
    parser.add_argument("--output", type=result_file, default="train_throughput.json")
    args = parser.parse_args()
    setting = (args.device, args.scenario, args.weighting, args.steps_per_batch)
    rows = {}
    for n_agents in args.n_agents:
        headline, *others = args.precisions
        by_precision: dict[str, list[float]] = {precision: [] for precision in args.precisions}
        reference = []
        # Interleaved so all see the same background load; MADDPG (same trainer and schedule,
        # no communication, float32) is the in-run reference.
        for _ in range(args.repeats):
            for precision, runs in by_precision.items():
                runs.append(measure(n_agents, args.frames, *setting, precision=precision))
            reference.append(measure(n_agents, args.frames, *setting, algorithm="maddpg"))
        runs = by_precision[headline]
        median = statistics.median(runs)
        rows[f"N={n_agents}"] = {
            "n_agents": n_agents,
            "median_frames_per_second": median,
            "runs_frames_per_second": runs,
            "maddpg_reference_median_frames_per_second": statistics.median(reference),
            "ratio_cdc_to_maddpg": round(median / statistics.median(reference), 3),
            "paper_budget_frames": default_frames(args.scenario, n_agents),
            "paper_budget_minutes_at_median": round(
                default_frames(args.scenario, n_agents) / median / 60, 1
            ),
            "target_frames_per_second": TARGET_FPS.get(n_agents),
            "meets_target": median >= TARGET_FPS[n_agents] if n_agents in TARGET_FPS else None,
            "precision": headline,
        }
        for precision in others:
            other = statistics.median(by_precision[precision])
            rows[f"N={n_agents}"][precision] = {
                "median_frames_per_second": other,
                "runs_frames_per_second": by_precision[precision],
                f"ratio_to_{headline}": round(other / median, 3),
                "meets_target": other >= TARGET_FPS[n_agents] if n_agents in TARGET_FPS else None,
            }
            print(f"N={n_agents:>2}: CDC {precision} median {other:8.1f} frames/s")
        print(
            f"N={n_agents:>2}: CDC median {median:8.1f} frames/s  runs {runs}; "
            f"MADDPG reference {statistics.median(reference):8.1f}"
        )
    path = write_result(
        args.output,
        {
            "scenario": args.scenario,
            "weighting": args.weighting,
            "frames_per_run": args.frames,
            "warmup_frames": 2_000,
            "schedule": (
                f"batch 1024, one update per 100 frames, {NUM_ENVS} envs x "
                f"{args.steps_per_batch} steps per collection"
            ),
            "results": rows,
        },
    )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
