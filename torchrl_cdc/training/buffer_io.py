"""A replay buffer's contents as a checkpoint entry, without pickle.

TorchRL's ``ReplayBuffer.dumps``/``loads`` reload memory-mapped tensordicts with
``allow_pickle=True``, which can execute code from the file. We store the transitions as a
flat dict of tensors, oldest first, inside the checkpoint (so the networks and the buffer they
were trained on are written, and survive a kill, together) and read them back with
``torch.load(weights_only=True)``; re-extending an empty buffer in that order restores both the
contents and the overwrite order. The sampler is uniform, so it has no state to restore.

Only the filled part is saved, copied out of the preallocated storage (a view of it would
serialise the whole capacity). A transition of ``N`` agents with observation size ``O`` and
action size ``A`` costs ``4 N (2 O + A + 1) + 2 N + 2`` bytes (float32 observation, next
observation, action and reward; bool done and terminated, per agent and for the team): 250
for Formation with ``N = 4``, ``O = 6``, ``A = 2``, so 24k frames take 6.0 MB and a full
buffer of 10^6 frames 250 MB.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict
from torchrl.data import ReplayBuffer

from torchrl_cdc.training.checkpoint import load_checkpoint

LEGACY_BUFFER_FILE = "replay_buffer.pt"


def replay_buffer_state(buffer: ReplayBuffer) -> dict[str, Any]:
    size = len(buffer)
    if size == 0:
        return {"size": 0, "data": {}}
    capacity = buffer.storage.max_size
    cursor = buffer.writer._cursor if size == capacity else 0
    order = torch.cat([torch.arange(cursor, size), torch.arange(0, cursor)])
    # Indexing with a tensor copies, so only ``size`` rows are serialised. "index" is the
    # buffer's own record of where each row sits; extending a buffer writes it anew.
    contents = buffer.storage[order].exclude("index")
    return {"size": size, "data": dict(contents.flatten_keys("/").items())}


def restore_replay_buffer(buffer: ReplayBuffer, state: dict[str, Any]) -> None:
    buffer.empty()
    if not state["size"]:
        return
    contents = TensorDict(state["data"], batch_size=[state["size"]]).unflatten_keys("/")
    buffer.extend(contents)


def saved_buffer_state(state: dict[str, Any], checkpoint: str | os.PathLike) -> dict | None:
    """The replay buffer saved with the checkpoint ``state`` read from ``checkpoint``, or None.

    Runs checkpointed before the buffer moved into ``last.pt`` kept it beside it, in
    :data:`LEGACY_BUFFER_FILE`; that file belongs to ``last.pt`` only.
    """
    if "replay_buffer" in state:
        return state["replay_buffer"]
    checkpoint = Path(checkpoint)
    legacy = checkpoint.with_name(LEGACY_BUFFER_FILE)
    if checkpoint.name == "last.pt" and legacy.is_file():
        return load_checkpoint(legacy)
    return None
