"""Save and restore a replay buffer's contents without pickle.

TorchRL's ``ReplayBuffer.dumps``/``loads`` reload memory-mapped tensordicts with
``allow_pickle=True``, which can execute code from the file. We store the transitions as a
flat dict of tensors, oldest first, and read them back with ``torch.load(weights_only=True)``;
re-extending an empty buffer in that order restores both the contents and the overwrite order.
The sampler is uniform, so it has no state to restore.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch
from tensordict import TensorDict
from torchrl.data import ReplayBuffer


def save_replay_buffer(buffer: ReplayBuffer, path: str | os.PathLike) -> None:
    size = len(buffer)
    if size == 0:
        data = {}
    else:
        contents = buffer.storage[:size]
        capacity = buffer.storage.max_size
        cursor = buffer.writer._cursor if size == capacity else 0
        if cursor:
            order = torch.cat([torch.arange(cursor, size), torch.arange(0, cursor)])
            contents = contents[order]
        data = {key: value for key, value in contents.flatten_keys("/").items()}
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save({"size": size, "data": data}, tmp)
    os.replace(tmp, path)


def load_replay_buffer(buffer: ReplayBuffer, path: str | os.PathLike) -> None:
    state = torch.load(path, map_location="cpu", weights_only=True)
    if not state["size"]:
        return
    contents = TensorDict(state["data"], batch_size=[state["size"]]).unflatten_keys("/")
    buffer.empty()
    buffer.extend(contents)
