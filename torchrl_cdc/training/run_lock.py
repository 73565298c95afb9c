"""An exclusive claim on a run, so that two processes never train it at once.

An advisory ``flock`` on a lock file, which names its holder (host and pid) for the refusal.
The kernel releases it when its holder dies (on NFS once the holder's lease expires), so a run
whose trainer was killed is never blocked by it. ``benchmarks/compare.py`` claims each run of a
grid with one beside the runs; the :class:`~torchrl_cdc.training.Trainer` claims its own folder
while it trains.
"""

from __future__ import annotations

import fcntl
import os
import socket
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


class RunClaimed(RuntimeError):
    """Another live process is training this run."""


@contextmanager
def claim(lock: Path, name: str) -> Iterator[None]:
    """Hold an exclusive ``flock`` on the file ``lock`` (created, and removed on release) while
    training the run ``name``; raise :class:`RunClaimed` if a live process holds it, even this
    one through another claim."""
    lock = Path(lock)
    lock.parent.mkdir(parents=True, exist_ok=True)
    while True:
        descriptor = os.open(lock, os.O_CREAT | os.O_RDWR)
        try:
            fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(descriptor)
            holder = lock.read_text().strip() if lock.exists() else ""
            raise RunClaimed(f"{name} is being trained by {holder or 'another process'}") from None
        try:
            current = os.stat(lock).st_ino == os.fstat(descriptor).st_ino
        except FileNotFoundError:
            current = False
        if current:
            break
        # The holder we waited on removed the file on release: lock the one that is there now.
        os.close(descriptor)
    try:
        os.ftruncate(descriptor, 0)
        os.write(descriptor, f"{socket.gethostname()} (pid {os.getpid()})".encode())
        yield
    finally:
        lock.unlink(missing_ok=True)
        os.close(descriptor)
