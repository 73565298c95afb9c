"""Environment throughput of the CDC tasks against VMAS's own ``simple_spread``.

For each team size (default 4 and 10) and 1024 vectorised environments, times steps with fixed
random actions (drawn once, outside the timed loop) of our four tasks and of VMAS's
``simple_spread`` with the same number of agents, through the same path for all: the TorchRL env
(``env.step``, with a ``RewardSum`` on both) and the raw VMAS env (``Environment.step``).
Environments are timed round-robin for several repeats so machine load affects them alike; the
medians and the ratios to ``simple_spread`` (target: at least 0.5) go to
``benchmarks/results/env_throughput.json`` with the command line, the machine and the code
version. It also times the assignment methods of
:mod:`torchrl_cdc.envs.assignment` on 1024 random problems, which justify its ``"auto"`` choice.

    python benchmarks/env_throughput.py [--n-agents 4 10] [--num-envs 1024] [--repeats 7]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import torch
from torchrl.envs import EnvBase, TransformedEnv, VmasEnv
from torchrl.envs.transforms import RewardSum

from torchrl_cdc.envs import SCENARIOS, make_env
from torchrl_cdc.envs.assignment import min_cost_assignment
from torchrl_cdc.training.cli import positive_int

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from common import result_file, write_result  # noqa: E402

TARGET_RATIO = 0.5
REFERENCE = "simple_spread"


def build(name: str, n_agents: int, num_envs: int, seed: int) -> EnvBase:
    if name == REFERENCE:
        base = VmasEnv(REFERENCE, num_envs=num_envs, n_agents=n_agents, seed=seed, max_steps=None)
        return TransformedEnv(
            base, RewardSum(in_keys=[base.reward_key], out_keys=[("agents", "episode_reward")])
        )
    # A horizon beyond the timed steps keeps resets out of the loop, as for simple_spread.
    return make_env(name, n_agents, num_envs, seed=seed, max_steps=10**9)


def stepper(env: EnvBase, path: str):
    """A zero-argument callable doing one step of ``env`` with fixed random actions."""
    td = env.reset()
    td = env.rand_action(td)
    if path == "torchrl":
        return lambda: env.step(td)
    raw = env.base_env._env
    actions = list(td["agents", "action"].unbind(1))
    return lambda: raw.step(actions)


def time_steps(step, steps: int) -> float:
    start = time.perf_counter()
    for _ in range(steps):
        step()
    return time.perf_counter() - start


def measure_envs(args: argparse.Namespace, path: str) -> dict[str, Any]:
    results: dict[str, Any] = {}
    for n_agents in args.n_agents:
        names = [REFERENCE, *SCENARIOS]
        steppers = {name: stepper(build(name, n_agents, args.num_envs, 0), path) for name in names}
        for step in steppers.values():
            time_steps(step, args.warmup)
        seconds: dict[str, list[float]] = {name: [] for name in names}
        for _ in range(args.repeats):
            for name in names:
                seconds[name].append(time_steps(steppers[name], args.steps))
        rates = {
            name: [args.num_envs * args.steps / s for s in values]
            for name, values in seconds.items()
        }
        medians = {name: statistics.median(values) for name, values in rates.items()}
        results[f"n_agents={n_agents}"] = {
            name: {
                "env_steps_per_s_median": round(medians[name]),
                "env_steps_per_s_repeats": [round(r) for r in rates[name]],
                "ratio_to_simple_spread": round(medians[name] / medians[REFERENCE], 3),
            }
            for name in names
        }
    return results


def measure_assignment(num_problems: int, repeats: int) -> dict[str, Any]:
    timings: dict[str, Any] = {}
    generator = torch.Generator().manual_seed(0)
    for n in (3, 4, 5, 6, 8, 10):
        cost = torch.rand(num_problems, n, n, generator=generator)
        row: dict[str, float] = {}
        for method in ("brute_force", "dp", "scipy", "auto"):
            if method == "brute_force" and n > 6:
                continue
            min_cost_assignment(cost, method)
            samples = []
            for _ in range(repeats):
                start = time.perf_counter()
                min_cost_assignment(cost, method)
                samples.append(time.perf_counter() - start)
            row[f"{method}_ms"] = round(1e3 * statistics.median(samples), 3)
        timings[f"n={n}"] = row
    return timings


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n-agents", type=positive_int, nargs="+", default=[4, 10])
    parser.add_argument("--num-envs", type=positive_int, default=1024)
    parser.add_argument("--steps", type=positive_int, default=25, help="timed steps per repeat")
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--repeats", type=positive_int, default=7)
    parser.add_argument("--threads", type=positive_int, default=1, help="torch intra-op threads")
    parser.add_argument(
        "--paths", choices=("torchrl", "vmas"), nargs="+", default=["torchrl", "vmas"]
    )
    parser.add_argument("--output", type=result_file, default="env_throughput.json")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    started = time.perf_counter()
    envs = {path: measure_envs(args, path) for path in args.paths}
    assignment = measure_assignment(args.num_envs, args.repeats)
    worst = min(
        entry["ratio_to_simple_spread"]
        for per_path in envs.values()
        for per_size in per_path.values()
        for name, entry in per_size.items()
        if name != REFERENCE
    )
    payload = {
        "settings": {
            "num_envs": args.num_envs,
            "steps_per_repeat": args.steps,
            "warmup_steps": args.warmup,
            "repeats": args.repeats,
            "paths": args.paths,
            "actions": "random, drawn once per env before timing; continuous",
        },
        "target_ratio": TARGET_RATIO,
        "worst_ratio": worst,
        "meets_target": worst >= TARGET_RATIO,
        "env_steps_per_s": envs,
        "assignment_1024_problems": assignment,
        "wall_s": round(time.perf_counter() - started, 1),
    }
    path = write_result(args.output, payload)
    for path, per_path in envs.items():
        for size, per_size in per_path.items():
            for name, entry in per_size.items():
                print(
                    f"{path:8s}{size:13s}{name:14s}"
                    f"{entry['env_steps_per_s_median']:>9d} env steps/s"
                    f"  ratio {entry['ratio_to_simple_spread']:.2f}"
                )
    print(f"worst ratio {worst:.2f} (target {TARGET_RATIO}); wrote {path}")


if __name__ == "__main__":
    main()
