"""Checkpoints that never execute code when loaded (``torch.load(..., weights_only=True)``).

A checkpoint holds the recipe's state (networks, targets, optimisers, exploration, counters),
the frame count, the best evaluation so far and every RNG state. Random-generator states are
stored as tensors and lists so that the safe loader accepts them.
"""

from __future__ import annotations

import json
import os
import pickle
import random
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import torch


def rng_state() -> dict[str, Any]:
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    version, internal, gauss = random.getstate()
    state = {
        "torch": torch.get_rng_state(),
        "numpy": {
            "kind": kind,
            "keys": torch.from_numpy(keys.astype(np.int64)),
            "pos": int(pos),
            "has_gauss": int(has_gauss),
            "cached": float(cached),
        },
        "python": {"version": version, "internal": list(internal), "gauss": gauss},
    }
    # Only once this process uses CUDA: reading its generators initialises CUDA (a context on
    # the GPU for a CPU run on a GPU machine, an error where another job holds the GPU), and a
    # process that never used it has drawn nothing from them.
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    """Restore what :func:`rng_state` saved.

    The generator states are read back on the CPU whatever ``map_location`` the checkpoint was
    loaded with (a run resumed on CUDA maps every tensor there, and the generators only take CPU
    byte tensors). CUDA generators are restored where the checkpoint has them and CUDA is
    available, one per device present in both; a CPU-only resume of a CUDA run skips them.
    """
    torch.set_rng_state(state["torch"].cpu())
    if "cuda" in state and torch.cuda.is_available():
        for device, cuda_state in enumerate(state["cuda"][: torch.cuda.device_count()]):
            torch.cuda.set_rng_state(cuda_state.cpu(), device)
    numpy_state = state["numpy"]
    np.random.set_state(
        (
            numpy_state["kind"],
            numpy_state["keys"].cpu().numpy().astype(np.uint32),
            numpy_state["pos"],
            numpy_state["has_gauss"],
            numpy_state["cached"],
        )
    )
    python_state = state["python"]
    random.setstate(
        (python_state["version"], tuple(python_state["internal"]), python_state["gauss"])
    )


@contextmanager
def replaced_atomically(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary file beside ``path`` to write; it replaces ``path`` only once written, so a
    process killed mid-write leaves the previous version."""
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    try:
        yield tmp
        # On disk before the rename, so that a machine that goes down just after it leaves
        # the new file whole rather than a renamed empty one.
        with open(tmp, "rb+") as handle:
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)  # a failed write (a full disk) leaves no partial file
        raise


def save_checkpoint(path: str | os.PathLike, payload: dict[str, Any]) -> None:
    """Write atomically, so a run killed mid-save keeps its previous checkpoint."""
    with replaced_atomically(path) as tmp:
        torch.save(payload, tmp)


def save_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` atomically: a reader never sees half a file."""
    with replaced_atomically(path) as tmp:
        tmp.write_text(text)


def save_json(path: str | os.PathLike, data: Any) -> None:
    """Write ``data`` as indented JSON atomically: a run's ``config.json`` is the one record of
    how to resume and evaluate it."""
    save_text(path, json.dumps(data, indent=2, default=str))


def save_policy(source: str | os.PathLike, dest: str | os.PathLike) -> None:
    """Write the policy weights of checkpoint ``source`` alone (and the frame they were saved
    at) to ``dest``: what :func:`~torchrl_cdc.training.load_run` needs to act, a few hundred
    kilobytes where a training checkpoint carries critic, optimisers and replay buffer."""
    state = load_checkpoint(source)
    # Cloned, so that a weight viewing a larger storage does not save all of it.
    policy = {key: value.clone() for key, value in state["policy"].items()}
    if not all(torch.isfinite(v).all() for v in policy.values() if v.is_floating_point()):
        raise ValueError(f"{source}: the policy has non-finite weights")
    Path(dest).parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(dest, {"policy": policy, "frames_done": int(state["frames_done"])})


def eval_policy_name(frames: int) -> str:
    """The policy-only checkpoint of the evaluation at ``frames`` (zero-padded: names sort in
    frame order)."""
    return f"policy_{frames:010d}.pt"


def one_line(error: Exception, limit: int = 300) -> str:
    """``load_state_dict``'s message (a key per line) on one line, cut to ``limit`` characters."""
    text = " ".join(str(error).split())
    return text if len(text) <= limit else text[: limit - 1] + "…"


class CorruptCheckpointError(ValueError):
    """A checkpoint file exists but cannot be read (truncated, overwritten, not a checkpoint)."""


def load_checkpoint(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> dict:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as error:
        refused = [line for line in str(error).splitlines() if "Unsupported global" in line]
        if not refused:
            raise _damaged(path, error) from error
        # An intact file holding objects the safe loader does not take (another tool's
        # checkpoint, say): torch's message names them.
        raise CorruptCheckpointError(
            f"{path} is not a checkpoint of this package: it holds objects that loading with "
            f"weights_only=True refuses ({refused[0].strip()}); the file itself is readable"
        ) from error
    except (RuntimeError, EOFError, OSError, ValueError) as error:
        raise _damaged(path, error) from error
    if not isinstance(state, dict):
        raise CorruptCheckpointError(f"{path} holds a {type(state).__name__}, not a checkpoint")
    return state


def _damaged(path: Path, error: BaseException) -> CorruptCheckpointError:
    return CorruptCheckpointError(
        f"{path} is truncated or corrupted and cannot be loaded ({type(error).__name__}: "
        f"{str(error).splitlines()[0] if str(error) else 'no detail'}). Checkpoints are "
        "written atomically, so this file was damaged after it was saved"
    )
