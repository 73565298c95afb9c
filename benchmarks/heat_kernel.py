"""Forward plus backward of ``stable_heat_kernel`` against the matrix-exponential reference.

For each team size (default 4 and 10) and a batch of 1024 float32 graphs with sigmoid strengths
(what the graph builder produces), times ``stable_heat_kernel`` forward and backward, and the
reference of the tests (P = 300 separate float64 ``torch.matrix_exp`` calls, autograd through
the selected entries) on the same graphs in the same run. Both are timed warm with torch's
default thread count, as medians over repeats; the reference, at seconds per call, gets fewer
repeats (``--reference-batch`` can time it on fewer graphs, scaled linearly to the batch; the
JSON and the table say so). The fast path is also checked against the reference on the graphs
the reference ran, and timed once more on one thread for context: the machine is shared, and
two threads suffer most when another process holds a core. Results go to
``benchmarks/results/heat_kernel.json``.

With ``--graphs-from RUN ...`` the graphs are instead the strengths a trained policy produces:
greedy episodes of each run's ``best.pt`` (a run folder or a shipped policy), sampled to the
batch, with the team size the run was trained at. Trained graphs diffuse differently from
random ones (the stable times ``p_hat`` lie later at N = 10), which the search's cost depends
on; the table then also gives the distribution of the latest ``p_hat`` index per graph. Results
go to ``heat_kernel_trained.json`` (``--output`` renames either file).

    python benchmarks/heat_kernel.py [--n-agents 4 10] [--batch 1024] [--repeats 30]
        [--reference-batch 1024] [--reference-repeats 3]
    python benchmarks/heat_kernel.py --graphs-from torchrl_cdc/pretrained/formation_N4 \
        benchmarks/results/runs/cdc_formation_N10_s2 --reference-batch 64

Targets (2-core CPU): at most 10 ms for N = 4 and 40 ms for N = 10, and at least 100x faster
than the reference.
"""

from __future__ import annotations

import argparse
import functools
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT / "tests"))

from common import repository_path, result_file, write_result  # noqa: E402
from heat_kernel_reference import reference_stable_heat_kernel  # noqa: E402

from torchrl_cdc.analysis import rollout_run  # noqa: E402
from torchrl_cdc.keys import AGENTS  # noqa: E402
from torchrl_cdc.modules import stable_heat_kernel  # noqa: E402
from torchrl_cdc.modules.heat_kernel import (  # noqa: E402
    DEFAULT_DELTA,
    _prepare_strength,
    _stable_selection,
    default_times,
)
from torchrl_cdc.training.cli import positive_int, run_directory  # noqa: E402
from torchrl_cdc.training.run_loader import load_run_configs  # noqa: E402

TARGET_MS = {4: 10.0, 10: 40.0}
TARGET_SPEEDUP = 100.0
OWN_FILES = ("torchrl_cdc/modules/heat_kernel.py", "benchmarks/heat_kernel.py")


def sigmoid_graphs(batch: int, n: int, seed: int) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    s = torch.sigmoid(torch.randn(batch, n, n, generator=gen))
    return 0.5 * (s + s.mT)


def run_kernel_settings(run_dir: Path) -> dict[str, Any]:
    """The stable-time grid and delta the run's heat kernel was trained with."""
    _, _, config, _ = load_run_configs(run_dir)
    if getattr(config, "weighting", None) != "heat":
        raise ValueError(f"{run_dir} does not weight with the stable heat kernel")
    return config.weighting_kwargs()


def trained_graphs(run_dir: Path, batch: int, seed: int, episodes: int) -> torch.Tensor:
    """``batch`` strength matrices drawn from the steps of greedy episodes of the run's
    ``best.pt`` (not those after an episode's end)."""
    rollout, _ = rollout_run(run_dir, episodes=episodes)
    strength = rollout.rollout.get(AGENTS.connectivity).float()
    within = torch.arange(strength.shape[1]) < rollout.lengths.unsqueeze(-1)  # [E, T]
    strength = strength[within]
    pick = torch.randint(
        0, strength.shape[0], (batch,), generator=torch.Generator().manual_seed(seed)
    )
    return strength[pick].contiguous()


def latest_stable_index(
    strength: torch.Tensor, times: torch.Tensor | None = None, delta: float = DEFAULT_DELTA
) -> dict[str, float]:
    """Quantiles over graphs of the largest grid index ``p_hat`` takes in the graph."""
    s = _prepare_strength(strength, None)
    grid = default_times() if times is None else times
    _, _, index, _ = _stable_selection(s, grid, delta, None)
    latest = index.flatten(1).amax(1).double()
    levels = torch.tensor([0.5, 0.9, 0.99, 1.0], dtype=torch.float64)
    return dict(zip(("median", "p90", "p99", "max"), torch.quantile(latest, levels).tolist()))


def forward_backward(function: Callable, strength: torch.Tensor, weight: torch.Tensor):
    """One timed call: forward, a weighted sum, backward to the strengths."""
    leaf = strength.detach().clone().requires_grad_(True)

    def run() -> torch.Tensor:
        heat = function(leaf)
        torch.autograd.grad((heat * weight.to(heat.dtype)).sum(), leaf)
        return heat

    return run


def time_ms(run: Callable, repeats: int, warmup: int) -> list[float]:
    for _ in range(warmup):
        run()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        times.append((time.perf_counter() - start) * 1e3)
    return times


def own_files_dirty() -> bool | None:
    try:
        status = subprocess.run(
            ["git", "status", "--porcelain", "--", *OWN_FILES],
            cwd=ROOT,
            capture_output=True,
            text=True,
            check=True,
        ).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    return bool(status.strip())


def summary(times: list[float]) -> dict[str, float | list[float]]:
    ordered = sorted(times)
    return {
        "median_ms": round(statistics.median(times), 3),
        "min_ms": round(ordered[0], 3),
        "p90_ms": round(ordered[min(len(ordered) - 1, int(0.9 * len(ordered)))], 3),
        "repeats": len(times),
    }


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-agents", type=positive_int, nargs="+", default=[4, 10])
    parser.add_argument("--batch", type=positive_int, default=1024)
    parser.add_argument("--repeats", type=positive_int, default=30)
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--reference-batch", type=positive_int, default=1024)
    parser.add_argument("--reference-repeats", type=positive_int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--graphs-from",
        type=run_directory,
        nargs="+",
        metavar="RUN",
        help="time on the strengths of these trained runs' policies instead of random graphs",
    )
    parser.add_argument("--episodes", type=positive_int, default=4, help="greedy episodes per run")
    parser.add_argument("--output", type=result_file, help="result file name")
    parser.add_argument("--no-write", action="store_true", help="print only")
    return parser.parse_args()


def time_fast_path(
    kernel: Callable, strength: torch.Tensor, weight: torch.Tensor, args: argparse.Namespace
):
    """``kernel`` forward+backward, forward only, and forward+backward on one thread."""
    fast = summary(time_ms(forward_backward(kernel, strength, weight), args.repeats, args.warmup))
    forward = summary(time_ms(lambda s=strength: kernel(s), args.repeats, args.warmup))
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    one_thread = summary(time_ms(forward_backward(kernel, strength, weight), args.repeats, 1))
    torch.set_num_threads(threads)
    return fast, forward, one_thread


def time_reference(
    reference: Callable, ref_strength: torch.Tensor, ref_weight: torch.Tensor, repeats: int
) -> dict:
    # Warm the reference's code paths on a few graphs: a full-size warm-up costs seconds.
    forward_backward(reference, ref_strength[:8], ref_weight[:8])()
    return summary(
        time_ms(
            forward_backward(reference, ref_strength, ref_weight),
            repeats,
            warmup=0,
        )
    )


def measure(
    strength: torch.Tensor, args: argparse.Namespace, kernel_settings: dict[str, Any]
) -> tuple[dict, tuple]:
    """Times one batch of graphs with the kernel on ``kernel_settings`` (``times``, ``delta``;
    empty: the defaults); returns its JSON entry and its table row."""
    kernel = functools.partial(stable_heat_kernel, **kernel_settings)
    reference_kernel = functools.partial(reference_stable_heat_kernel, **kernel_settings)
    n = strength.shape[-1]
    weight = torch.randn(args.batch, n, n, generator=torch.Generator().manual_seed(n))
    fast, forward, one_thread = time_fast_path(kernel, strength, weight, args)

    ref_batch = min(args.reference_batch, args.batch)
    ref_strength, ref_weight = strength[:ref_batch], weight[:ref_batch]
    reference = time_reference(reference_kernel, ref_strength, ref_weight, args.reference_repeats)
    scale = args.batch / ref_batch
    reference_ms = reference["median_ms"] * scale
    max_error = (kernel(ref_strength) - reference_kernel(ref_strength)).abs().max().item()
    speedup = reference_ms / fast["median_ms"]
    target = TARGET_MS.get(n)
    result = {
        "stable_heat_kernel_forward_backward": fast,
        "stable_heat_kernel_forward_only": forward,
        "stable_heat_kernel_forward_backward_one_thread": one_thread,
        "reference_forward_backward": {
            **reference,
            "batch_timed": ref_batch,
            "scaled_to_batch": args.batch,
            "median_ms_at_batch": round(reference_ms, 1),
        },
        "speedup": round(speedup, 1),
        "max_abs_error_vs_reference": max_error,
        "target_ms": target,
        "meets_time_target": None if target is None else fast["median_ms"] <= target,
        "meets_speedup_target": speedup >= TARGET_SPEEDUP,
    }
    row = (n, fast, forward, one_thread, reference_ms, ref_batch, speedup, max_error, target)
    return result, row


def print_table(rows: list[tuple], batch: int) -> None:
    print(f"\nbatch {batch}, float32, torch threads {torch.get_num_threads()}")
    header = (
        f"{'N':>3} {'fwd+bwd ms':>11} {'(min)':>8} {'fwd ms':>8} {'1 thread':>9} "
        f"{'reference ms':>13} {'speed-up':>9} {'max err':>9} {'target':>7}"
    )
    print(header)
    for n, fast, forward, one, reference_ms, ref_batch, speedup, error, target in rows:
        scaled = "*" if ref_batch != batch else " "
        met = "-" if target is None else ("ok" if fast["median_ms"] <= target else "MISSED")
        print(
            f"{n:>3} {fast['median_ms']:>11.2f} {fast['min_ms']:>8.2f} "
            f"{forward['median_ms']:>8.2f} "
            f"{one['median_ms']:>9.2f} {reference_ms:>12.0f}{scaled} {speedup:>8.0f}x "
            f"{error:>9.1e} {met:>7}"
        )
    if any(row[5] != batch for row in rows):
        print(f"* reference timed on {rows[0][5]} graphs and scaled linearly to {batch}")


def write(results: dict, args: argparse.Namespace, load_at_start: tuple) -> None:
    if args.graphs_from:
        strengths = (
            f"sampled from {args.episodes} greedy episodes of each run's best.pt (key: the run)"
        )
    else:
        strengths = "sigmoid(randn) symmetrised, like the graph builder's output"
    default_name = "heat_kernel_trained.json" if args.graphs_from else "heat_kernel.json"
    path = write_result(
        args.output or default_name,
        {
            "heat_kernel_code_dirty": own_files_dirty(),
            "load_average_at_start": load_at_start,
            "settings": {
                "batch": args.batch,
                "dtype": "float32",
                "strengths": strengths,
                "loss": "sum(H * w) with a fixed random w, backward to the strengths",
                "repeats": args.repeats,
                "warmup": args.warmup,
                "reference": "tests/heat_kernel_reference.py::reference_stable_heat_kernel: 300 "
                "float64 torch.matrix_exp calls, autograd through the selected entries",
                "reference_repeats": args.reference_repeats,
                "seed": args.seed,
            },
            "targets": {"ms": TARGET_MS, "speedup": TARGET_SPEEDUP},
            "results": results,
        },
    )
    print(f"wrote {path}")


def main() -> None:
    args = parse_args()
    load_at_start = os.getloadavg()
    if args.graphs_from:
        cases = {}
        for run in args.graphs_from:
            try:
                settings = run_kernel_settings(run)
                graphs = trained_graphs(run, args.batch, args.seed, args.episodes)
            except (ValueError, FileNotFoundError) as error:  # e.g. a run without a graph
                raise SystemExit(f"--graphs-from {run}: {error}") from None
            cases[repository_path(run)] = (graphs, settings)
    else:
        cases = {
            f"n_agents={n}": (sigmoid_graphs(args.batch, n, args.seed + n), {})
            for n in args.n_agents
        }
    results = {}
    rows = []
    for name, (strength, settings) in cases.items():
        results[name], row = measure(strength, args, settings)
        if args.graphs_from:
            results[name]["n_agents"] = strength.shape[-1]
            results[name]["kernel"] = {
                "time_step": float(settings["times"][0]),
                "num_times": len(settings["times"]),
                "delta": settings["delta"],
            }
            latest = latest_stable_index(strength, **settings)
            results[name]["latest_p_hat_index_per_graph"] = latest
            print(f"{name}: latest p_hat index per graph {latest}")
        rows.append(row)
        print(f"{name}: done", file=sys.stderr)
    print_table(rows, args.batch)
    print(f"load average at the end: {os.getloadavg()}")
    if not args.no_write:
        write(results, args, load_at_start)


if __name__ == "__main__":
    main()
