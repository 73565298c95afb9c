"""Where one CDC update spends its time: torch profiler, top operators by self CPU time.

Fills a replay buffer with real Formation transitions, then profiles ``recipe.update`` (one
gradient step of the paper's batch of 1024, target update included) and writes the top
operators and the mean wall time per update to ``benchmarks/results/profile_update_N<n>.json``
(``profile_update_N<n>_bfloat16.json`` with ``--precision bfloat16``: the update under autocast,
as ``TrainConfig.precision`` runs it).

With ``--batch-sizes``, it times updates of each batch size instead (interleaved, medians) and
fits ``ms = fixed + per_sample * batch`` (``update_cost_by_batch_N<n>.json``): the part of an
update that does not shrink with the batch, which decides what four updates of 512 (CDC's
default schedule) cost against one of 1024.

With ``--run RUN_DIR``, it profiles the update of a trained run instead: the whole recipe
(policy, critic, targets, optimisers) and the replay buffer from the run's
``checkpoints/last.pt``, at the run's own batch size. What an update costs late in
training can differ from a fresh network's (the heat kernel's search depends on the learned
graphs); the result is ``profile_update_<run folder>.json``.

    python benchmarks/profile_update.py --n-agents 4 10 [--precision bfloat16]
    python benchmarks/profile_update.py --n-agents 4 --batch-sizes 64 256 512 1024
    python benchmarks/profile_update.py --run runs/cdc_formation_N10_s2
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch
from torch.profiler import profile

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import repository_path, write_result  # noqa: E402

from torchrl_cdc.algorithms import CDCConfig, CDCRecipe, OffPolicySchedule  # noqa: E402
from torchrl_cdc.algorithms.base import TRANSITION_KEYS, broadcast_group_flags  # noqa: E402
from torchrl_cdc.envs import make_env  # noqa: E402
from torchrl_cdc.training.cli import positive_int  # noqa: E402
from torchrl_cdc.training.config import PRECISIONS, update_autocast  # noqa: E402
from torchrl_cdc.training.run_loader import LoadedRun, load_run, make_run_env  # noqa: E402


def filled_recipe(n_agents: int, scenario: str, batch_size: int = 1024) -> CDCRecipe:
    torch.manual_seed(0)
    env = make_env(scenario, n_agents, 100, seed=0)
    # By default the paper's batch of 1024, which issue 20's targets are on.
    recipe = CDCRecipe(env, CDCConfig(schedule=OffPolicySchedule(batch_size=batch_size)))
    return fill(recipe, env)


def trained_recipe(run_dir: Path) -> LoadedRun:
    """The run as its ``last.pt`` left it, replay buffer included (refilled by its own policy's
    rollouts if the run was saved without it)."""
    torch.manual_seed(0)
    env = make_run_env(run_dir, 100, seed=0)
    loaded = load_run(run_dir, env, checkpoint="last.pt", with_recipe=True, with_replay_buffer=True)
    loaded.recipe.policy.train()
    if not len(loaded.recipe.replay_buffer):
        fill(loaded.recipe, env)
    return loaded


def fill(recipe: CDCRecipe, env) -> CDCRecipe:
    rollout = env.rollout(21, recipe.collector_policy, break_when_any_done=False)
    recipe.replay_buffer.extend(broadcast_group_flags(rollout.select(*TRANSITION_KEYS).reshape(-1)))
    return recipe


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-agents", type=int, nargs="+", default=[4, 10])
    parser.add_argument("--scenario", default="formation")
    parser.add_argument("--updates", type=int, default=20)
    parser.add_argument("--top", type=int, default=20)
    parser.add_argument("--precision", choices=PRECISIONS, default="float32")
    parser.add_argument(
        "--batch-sizes", type=positive_int, nargs="+", help="time these instead (two or more)"
    )
    parser.add_argument("--run", type=Path, help="profile this trained run's update instead")
    args = parser.parse_args()
    # Refused rather than dropped: each would silently not apply to what is timed and written.
    if args.precision != "float32" and (args.run or args.batch_sizes):
        parser.error("--precision applies to the default profile only, not --run or --batch-sizes")
    if args.run:
        for flag, dest in (("--batch-sizes", "batch_sizes"), ("--n-agents", "n_agents")):
            if getattr(args, dest) not in (None, parser.get_default(dest)):
                parser.error(f"--run profiles the run's own team size and batch: drop {flag}")
        if args.scenario != parser.get_default("scenario"):
            parser.error("--run profiles the run's own task: drop --scenario")
    if args.batch_sizes is not None and len(set(args.batch_sizes)) < 2:
        parser.error("--batch-sizes needs two sizes or more: the cost per row is a fitted slope")
    if args.run:
        profile_trained(args.run, args.updates, args.top)
        return
    if args.batch_sizes:
        for n_agents in args.n_agents:
            cost_by_batch(n_agents, args.scenario, args.batch_sizes, args.updates)
        return
    suffix = "" if args.precision == "float32" else f"_{args.precision}"
    for n_agents in args.n_agents:
        recipe = filled_recipe(n_agents, args.scenario)
        with update_autocast(args.precision, "cpu"):
            per_update_ms, top = profile_updates(recipe, args.updates, args.top)
        path = write_result(
            f"profile_update_N{n_agents}{suffix}.json",
            {
                "scenario": args.scenario,
                "n_agents": n_agents,
                "batch_size": recipe.schedule.batch_size,
                "precision": args.precision,
                "updates": args.updates,
                "wall_ms_per_update": round(per_update_ms, 2),
                "top_ops_by_self_cpu": top,
            },
        )
        print(f"N={n_agents}: {per_update_ms:.1f} ms per update; wrote {path}")
        for row in top[:10]:
            print(f"  {row['self_cpu_share']:6.1%}  {row['op']}")


def profile_trained(run_dir: Path, updates: int, top: int) -> None:
    try:
        loaded = trained_recipe(run_dir)
    except (ValueError, FileNotFoundError) as error:
        raise SystemExit(f"{run_dir}: {error}") from error
    per_update_ms, rows = profile_updates(loaded.recipe, updates, top)
    path = write_result(
        f"profile_update_{run_dir.name}.json",
        {
            "run": repository_path(run_dir),
            "scenario": loaded.train_config.scenario,
            "n_agents": loaded.train_config.n_agents,
            "frames_trained": loaded.checkpoint_frames,
            "batch_size": loaded.recipe.schedule.batch_size,
            "updates": updates,
            "wall_ms_per_update": round(per_update_ms, 2),
            "top_ops_by_self_cpu": rows,
        },
    )
    print(f"{run_dir}: {per_update_ms:.1f} ms per update; wrote {path}")
    for row in rows[:10]:
        print(f"  {row['self_cpu_share']:6.1%}  {row['op']}")


def cost_by_batch(n_agents: int, scenario: str, batch_sizes: list[int], updates: int) -> None:
    recipes = {batch: filled_recipe(n_agents, scenario, batch) for batch in batch_sizes}
    for recipe in recipes.values():
        ms_per_update(recipe, 3)  # warm-up: allocator, oneDNN primitives
    timings: dict[int, list[float]] = {batch: [] for batch in batch_sizes}
    for _ in range(updates):  # interleaved, so every batch size sees the same background
        for batch, recipe in recipes.items():
            timings[batch].append(ms_per_update(recipe, 1))
    medians = {batch: statistics.median(values) for batch, values in timings.items()}
    fit = statistics.linear_regression(list(medians), list(medians.values()))
    per_100_frames = {
        "one_update_of_1024_ms": round(medians[1024], 2) if 1024 in medians else None,
        "four_updates_of_512_ms": round(4 * medians[512], 2) if 512 in medians else None,
    }
    path = write_result(
        f"update_cost_by_batch_N{n_agents}.json",
        {
            "scenario": scenario,
            "n_agents": n_agents,
            "updates_per_batch_size": updates,
            "median_ms_per_update": {str(batch): round(ms, 2) for batch, ms in medians.items()},
            "fit_fixed_ms": round(fit.intercept, 2),
            "fit_ms_per_sample": round(fit.slope, 4),
            "update_time_per_100_frames": per_100_frames,
        },
    )
    print(f"N={n_agents}: {medians}; fixed {fit.intercept:.1f} ms + {fit.slope:.3f} ms/sample")
    print(f"wrote {path}")


def ms_per_update(recipe: CDCRecipe, updates: int) -> float:
    """Mean wall milliseconds of ``updates`` updates on freshly sampled batches."""
    start = time.perf_counter()
    for _ in range(updates):
        recipe.update(recipe.replay_buffer.sample())
    return (time.perf_counter() - start) * 1000 / updates


def profile_updates(recipe: CDCRecipe, updates: int, top: int) -> tuple[float, list[dict]]:
    """Mean wall ms of one update, then the top operators of ``updates`` profiled ones."""
    ms_per_update(recipe, 3)  # warm-up: allocator, oneDNN primitives
    per_update_ms = ms_per_update(recipe, updates)
    with profile() as profiler:
        for _ in range(updates):
            recipe.update(recipe.replay_buffer.sample())
    events = sorted(profiler.key_averages(), key=lambda e: e.self_cpu_time_total, reverse=True)
    total = sum(e.self_cpu_time_total for e in events)
    rows = [
        {
            "op": event.key,
            "self_cpu_ms_per_update": round(event.self_cpu_time_total / 1000 / updates, 3),
            "self_cpu_share": round(event.self_cpu_time_total / total, 4),
            "calls_per_update": event.count / updates,
        }
        for event in events[:top]
    ]
    return per_update_ms, rows


if __name__ == "__main__":
    main()
