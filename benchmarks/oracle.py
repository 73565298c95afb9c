"""The scripted oracle and the random policy on every task at the paper's two sizes.

The oracle (:mod:`torchrl_cdc.envs.oracles`) reads the simulator state, which no trained
policy sees: on Navigation, Formation and Line it steers every agent to its assigned target, a
reference for what the task allows; on Pack every agent heads for the landmark, a heuristic
that a trained team can beat. The random policy is the floor. Both run 100 episodes on the seed
of ``evaluate_run`` and the analyses. Writes ``oracle.json`` and ``oracle.md`` in the
results folder:

    python benchmarks/oracle.py
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import (
    BASIC_SIZE,
    RESULTS,
    SCALABLE_SIZE,
    json_path,
    script_command,
    write_page,
    write_result,
)  # noqa: E402

from torchrl_cdc.envs import METRICS, evaluate, make_env, oracle_policy  # noqa: E402
from torchrl_cdc.training.cli import positive_int  # noqa: E402
from torchrl_cdc.training.evaluation import EVALUATION_SEED  # noqa: E402


def policies_on(scenario: str, n_agents: int, episodes: int, seed: int) -> dict[str, dict]:
    """``{"oracle": metrics, "random": metrics}`` over ``episodes`` episodes on one task."""
    results = {}
    for name in ("oracle", "random"):
        torch.manual_seed(seed)  # random actions come from torch's generator, not the env's
        env = make_env(scenario, n_agents, episodes, seed=seed)
        policy = oracle_policy(env) if name == "oracle" else env.rand_action
        results[name] = evaluate(policy, env, episodes)
    return results


TABLE_HEADER = ["| task | N | policy | metrics |", "|---|---|---|---|"]


def table_rows(rows: list[dict]) -> list[str]:
    lines = []
    for row in rows:
        for name in ("oracle", "random"):
            metrics = ", ".join(
                f"{metric} {stats['mean']:.2f} ± {stats['std']:.2f}"
                for metric, stats in row[name].items()
            )
            lines.append(f"| {row['scenario']} | {row['n_agents']} | {name} | {metrics} |")
    return lines


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--episodes", type=positive_int, default=100)
    parser.add_argument("--seed", type=int, default=EVALUATION_SEED)
    parser.add_argument("--scenarios", nargs="+", default=list(METRICS), choices=list(METRICS))
    parser.add_argument("--out", type=json_path, default=RESULTS / "oracle.json")
    args = parser.parse_args(argv)
    rows = []
    print("\n".join(TABLE_HEADER))
    for scenario in args.scenarios:
        for n_agents in (BASIC_SIZE[scenario], SCALABLE_SIZE[scenario]):
            results = policies_on(scenario, n_agents, args.episodes, args.seed)
            rows.append({"scenario": scenario, "n_agents": n_agents, **results})
            print("\n".join(table_rows(rows[-1:])))
    run_command = script_command("oracle.py", argv)
    path = write_result(
        args.out.resolve(),
        {"command": run_command, "episodes": args.episodes, "seed": args.seed, "tasks": rows},
    )
    header = (
        "# The scripted oracle and the random policy\n\n"
        f"Mean ± std over {args.episodes} episodes (seed {args.seed}, that of `evaluate.py` "
        "and the analyses of trained runs). The oracle reads the simulator state, which no "
        "trained policy sees. On Navigation, Formation and Line it steers each agent to its "
        "assigned target, a reference for what the task allows; on Pack every agent heads for "
        "the landmark, a heuristic a trained team can beat."
    )
    lines = [header, "", f"    {run_command}", "", *TABLE_HEADER, *table_rows(rows), ""]
    page = write_page(path, "\n".join(lines))
    print(f"wrote {path} and {page}")
    return rows


if __name__ == "__main__":
    main(sys.argv[1:])
