"""Which critic shape fits a fixed behaviour's value fastest (see torchrl_cdc.analysis.critic_fit).

    python benchmarks/critic_fit.py [--envs 400] [--steps 1500] [--seeds 0 1]
        [--out benchmarks/results/critic_fit.json]

Data: Formation N = 4, ``--envs`` episodes of 100 steps from each of two behaviours: uniform random
actions (what the replay buffer holds at the start) and the shipped Formation policy with the
training noise (Gaussian, sigma 0.3: what it holds late). A fifth of each behaviour's episodes is
held out. Each of an episode's first 50 steps is labelled with its discounted return over the 50
steps from it (that one included). Writes the JSON (command, code version, errors per shape, step
and seed) and a Markdown table beside it (``.md``).
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import torch  # noqa: E402
from common import RESULTS, json_path, write_page, write_result  # noqa: E402
from tensordict.nn import TensorDictSequential  # noqa: E402
from torchrl.envs.utils import ExplorationType, set_exploration_type  # noqa: E402
from torchrl.modules import AdditiveGaussianModule  # noqa: E402

from torchrl_cdc.analysis.critic_fit import collect_values, compare_critic_shapes  # noqa: E402
from torchrl_cdc.envs import make_env  # noqa: E402
from torchrl_cdc.keys import AGENTS  # noqa: E402
from torchrl_cdc.pretrained import load_pretrained  # noqa: E402
from torchrl_cdc.training.cli import positive_int  # noqa: E402

GAMMA = 0.95  # the paper's discount
NOISE = 0.3  # the training exploration noise
HORIZON = 50  # Formation's episode length
BEHAVIOURS = ("uniform random actions", "shipped policy + noise 0.3")


def datasets(envs: int, seed: int) -> dict:
    loaded, _ = load_pretrained("formation_N4")
    # Episodes twice the task's 50 steps, so that each of the first 50 has 50 steps ahead.
    env = make_env("formation", 4, envs, seed=seed, max_steps=2 * HORIZON)
    noise = AdditiveGaussianModule(
        env.full_action_spec[AGENTS.action],
        sigma_init=NOISE,
        sigma_end=NOISE,
        action_key=AGENTS.action,
    )
    policies = dict(zip(BEHAVIOURS, (None, TensorDictSequential(loaded.policy, noise))))
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        return {
            name: collect_values(env, policy, 2 * HORIZON, GAMMA, keep=HORIZON)
            for name, policy in policies.items()
        }


def table(results: dict, report_at: list[int]) -> str:
    lines = []
    for behaviour, shapes in results.items():
        lines += [f"\n## {behaviour}\n", "| critic | " + " | ".join(f"step {s}" for s in report_at)]
        lines[-1] += " |"
        lines.append("|---" * (len(report_at) + 1) + "|")
        for shape, per_step in shapes.items():
            cells = [
                f"{statistics.mean(errors):.3f} ({', '.join(f'{e:.3f}' for e in errors)})"
                for errors in (per_step[str(s)] for s in report_at)
            ]
            lines.append(f"| {shape} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--envs", type=positive_int, default=400)
    parser.add_argument("--steps", type=positive_int, default=1500)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--data-seed", type=int, default=12_345)
    parser.add_argument("--out", type=json_path, default=RESULTS / "critic_fit.json")
    args = parser.parse_args(argv)
    report_at = sorted({s for s in (100, 250, 500, 1000, args.steps) if s <= args.steps})
    results = {}
    for behaviour, data in datasets(args.envs, args.data_seed).items():
        train, test = data.split(held_out=0.2)
        fitted = compare_critic_shapes(
            train, test, steps=args.steps, report_at=report_at, seeds=args.seeds
        )
        results[behaviour] = {
            shape: {str(step): errors for step, errors in per_step.items()}
            for shape, per_step in fitted.items()
        }
    path = write_result(
        args.out.resolve(),
        {"gamma": GAMMA, "envs": args.envs, "steps": args.steps, "results": results},
    )
    header = (
        "# Critic shapes fitting a fixed behaviour's value (Formation N = 4)\n\n"
        f"Written by `python benchmarks/critic_fit.py` ({path.name} has the command and code "
        "version). Held-out mean squared error of Q against the Monte-Carlo return-to-go, over "
        "the returns' variance (1 = predicting the mean), after each number of Adam steps "
        f"(batch 1024, lr 1e-3); mean over initialisation seeds {args.seeds}, then each seed. "
        f"{args.envs} episodes per behaviour, a fifth held out; each of an episode's first 50 "
        "steps labelled with its discounted return (gamma 0.95) over the 50 steps from it.\n"
    )
    print(write_page(path, header + table(results, report_at)).read_text())
    return results


if __name__ == "__main__":
    main()
