"""Does ``torch.compile`` (inductor, CPU) make one CDC update cheaper? Part by part.

Fills a replay buffer with real Formation transitions (as ``profile_update.py`` does), then for
each part of the update compiles that part's ``forward`` in place and times ``recipe.update``
against the eager forward in alternating blocks of the same process, so that load on the
machine hits both alike. Writes ``benchmarks/results/compile_probe_N<n>.json``: per part the
one-off compile time, the median eager and compiled milliseconds per update and their ratio.

The parts are the networks' own ``nn.Module`` forwards (``forward`` is replaced on the
instance, so the losses' functional parameters still swap in by name): the critic
(``RecurrentQNetwork``), the pairwise graph of Eqs. 1-2 (``PairwiseGraph``), the heat-kernel
weighting of Eqs. 3-6 (``MessageWeighting``), the policy head of Eq. 7, and all four at once.
``--whole-loss`` also tries ``torch.compile`` of the whole ``CDCLoss`` and records whether it
compiles at all.

    python benchmarks/compile_probe.py --n-agents 4 [--whole-loss]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch
from torch import nn

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import write_result  # noqa: E402
from profile_update import filled_recipe, ms_per_update  # noqa: E402

from torchrl_cdc.algorithms import CDCRecipe  # noqa: E402
from torchrl_cdc.modules.attention import MessageWeighting  # noqa: E402
from torchrl_cdc.modules.critic import RecurrentQNetwork  # noqa: E402
from torchrl_cdc.modules.graph_builder import PairwiseGraph  # noqa: E402
from torchrl_cdc.modules.policy_head import ContinuousHead  # noqa: E402

PARTS: dict[str, tuple[type[nn.Module], ...]] = {
    "critic": (RecurrentQNetwork,),
    "pairwise_graph": (PairwiseGraph,),
    "heat_kernel_weighting": (MessageWeighting,),
    "policy_head": (ContinuousHead,),
}
PARTS["all"] = tuple(kind for kinds in PARTS.values() for kind in kinds)


def networks(recipe: CDCRecipe) -> list[nn.Module]:
    loss = recipe.loss_module
    return [*loss.actor_network.modules(), *loss.value_network.modules()]


def probe_part(recipe: CDCRecipe, kinds: tuple[type[nn.Module], ...], rounds: int, updates: int):
    modules = [module for module in networks(recipe) if isinstance(module, kinds)]
    eager = {module: module.forward for module in modules}
    compiled = {module: torch.compile(module.forward, dynamic=False) for module in modules}

    def use(forwards: dict) -> None:
        for module, forward in forwards.items():
            module.forward = forward

    use(compiled)
    start = time.perf_counter()
    for _ in range(2):  # the second call catches a recompilation for the target parameters
        recipe.update(recipe.replay_buffer.sample())
    compile_s = time.perf_counter() - start
    timings: dict[str, list[float]] = {"eager": [], "compiled": []}
    for _ in range(rounds):
        for name, forwards in (("eager", eager), ("compiled", compiled)):
            use(forwards)
            ms_per_update(recipe, 1)  # not timed: the first call after a swap
            timings[name].append(ms_per_update(recipe, updates))
    use(eager)
    eager_ms, compiled_ms = (statistics.median(timings[name]) for name in ("eager", "compiled"))
    return {
        "modules": len(modules),
        "compile_s": round(compile_s, 1),
        "eager_ms_per_update": round(eager_ms, 1),
        "compiled_ms_per_update": round(compiled_ms, 1),
        "speedup": round(eager_ms / compiled_ms, 3),
    }


def probe_whole_loss(recipe: CDCRecipe) -> dict:
    eager_loss = recipe.loss_module
    recipe.loss_module = torch.compile(eager_loss)
    start = time.perf_counter()
    try:
        recipe.update(recipe.replay_buffer.sample())
    except Exception as error:  # noqa: BLE001 (the failure is the result)
        return {"compiles": False, "error": f"{type(error).__name__}: {error}"[:300]}
    finally:
        recipe.loss_module = eager_loss
    return {"compiles": True, "compile_s": round(time.perf_counter() - start, 1)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-agents", type=int, nargs="+", default=[4])
    parser.add_argument("--scenario", default="formation")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--updates", type=int, default=4, help="timed updates per round")
    parser.add_argument("--whole-loss", action="store_true")
    args = parser.parse_args()
    for n_agents in args.n_agents:
        recipe = filled_recipe(n_agents, args.scenario)
        ms_per_update(recipe, 3)  # warm-up: allocator, oneDNN primitives
        parts = {}
        for part, kinds in PARTS.items():
            parts[part] = probe_part(recipe, kinds, args.rounds, args.updates)
            torch._dynamo.reset()
            print(f"N={n_agents} {part}: {parts[part]}", flush=True)
        payload = {
            "scenario": args.scenario,
            "n_agents": n_agents,
            "batch_size": recipe.schedule.batch_size,
            "parts": parts,
        }
        if args.whole_loss:
            payload["whole_loss"] = probe_whole_loss(recipe)
            print(f"N={n_agents} whole loss: {payload['whole_loss']}", flush=True)
        path = write_result(f"compile_probe_N{n_agents}.json", payload)
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
