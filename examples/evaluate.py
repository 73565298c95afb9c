"""Evaluate a saved run: ``python examples/evaluate.py DIR [--n-agents M] [--episodes K]``.

Prints the paper's metrics as JSON; ``--n-agents`` runs the trained policy with another team size.
``--pretrained NAME`` evaluates a policy shipped with the package instead of a run directory
(``--pretrained list`` names them), and ``--gif PATH`` draws one greedy episode (with the
communication graph for CDC and its ablations, the agents alone for MADDPG and IPPO).
"""

import argparse
import fnmatch
import importlib.util
import json
import sys
from pathlib import Path

from torchrl_cdc.envs import check_vmas_task
from torchrl_cdc.pretrained import available, pretrained_run_dir
from torchrl_cdc.training.checkpoint import save_text
from torchrl_cdc.training.cli import output_file
from torchrl_cdc.training.evaluation import EVALUATION_SEED, evaluate_run
from torchrl_cdc.training.run_loader import load_run_configs


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("run_dir", type=Path, nargs="?")
    parser.add_argument("--pretrained", metavar="NAME", help="a shipped policy, e.g. formation_N4")
    parser.add_argument(
        "--gif", type=output_file(".gif"), help="also draw one greedy episode as a GIF here"
    )
    parser.add_argument("--n-agents", type=int, default=None)
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument(
        "--checkpoint",
        default="best.pt",
        help="a file in DIR/checkpoints: best.pt, last.pt or an evaluation's policy_<frames>.pt",
    )
    parser.add_argument("--seed", type=int, default=EVALUATION_SEED)
    parser.add_argument("--device", default=None)
    parser.add_argument("--json", type=output_file(".json"), help="also write the result here")
    args = parser.parse_args(argv)
    if args.pretrained == "list":
        print("\n".join(available()))
        return {}
    if (args.run_dir is None) == (args.pretrained is None):
        parser.error("give a run directory or --pretrained NAME (not both)")
    if args.json is not None and (args.json.parent / "config.json").is_file():
        # eval.json, and eval_<frames>.json: the result a --frames extension kept.
        if args.json.name == "config.json" or fnmatch.fnmatch(args.json.name, "eval*.json"):
            parser.error(
                f"--json {args.json} would replace the run's own record; pick another file"
            )
    if args.gif is not None and (args.gif.parent.parent / "config.json").is_file():
        if args.gif.parent.name == "analysis" and args.gif.exists():
            parser.error(f"--gif {args.gif} would replace the run's analysis; pick another file")
    if args.gif and importlib.util.find_spec("matplotlib") is None:
        parser.error("--gif needs matplotlib: pip install 'torchrl-cdc[plot]'")
    try:
        run_dir = args.run_dir or pretrained_run_dir(args.pretrained)
        if args.gif:
            check_vmas_task(load_run_configs(run_dir)[1].scenario, "--gif's drawings")
        result = evaluate_run(
            run_dir,
            n_agents=args.n_agents,
            episodes=args.episodes,
            checkpoint=args.checkpoint,
            seed=args.seed,
            device=args.device,
        )
    except (ValueError, FileNotFoundError) as error:
        parser.error(str(error))
    text = json.dumps(result, indent=2, default=str)
    print(text)
    summary = ", ".join(f"{k} {v['mean']:.3f}" for k, v in result["metrics"].items())
    print(f"{args.pretrained or run_dir}: {result['episodes']} greedy episodes: {summary}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        save_text(args.json, text)
    if args.gif:
        # The analysis layer draws with matplotlib (the ``plot`` extra); evaluation does not.
        from torchrl_cdc.analysis import rollout_run
        from torchrl_cdc.analysis.plots import save_gif

        try:
            rollout, _ = rollout_run(
                run_dir,
                episodes=1,
                n_agents=args.n_agents,
                checkpoint=args.checkpoint,
                seed=args.seed,
                device=args.device,
                graph=None,
            )
        except ValueError as error:
            parser.error(f"--gif: {error} (the evaluation above is complete)")
        args.gif.parent.mkdir(parents=True, exist_ok=True)
        print(f"one episode drawn in {save_gif(rollout, 0, args.gif)}")
    return result


if __name__ == "__main__":
    main(sys.argv[1:])
