"""Periodic checkpoints of long learning stages, so that a killed run resumes where it stopped.

A checkpoint is a stored file (``ta_torch.store``: safetensors, never pickle, format, dynamics version and
checksums checked): the stage's tensors plus metadata holding its counters and the key of the run that wrote it.
It is written atomically every ``every_s`` seconds and removed when the stage ends. It is a file under
``checkpoint.dir`` named by a hash of what defines the stage's result (minus what does not change results:
output paths, logging, figures), so rerunning the same command finds it whatever its output directory.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import torch

from ta_torch.store import Kind, StoreError, read_header, read_tensors, write

FORMAT_VERSION = "2"  # 2: written by ta_torch.store (kind, dynamics version, checksums); 1: before it, unversioned


class CheckpointError(StoreError):
    """A checkpoint file that cannot be resumed from; the message says why and what to do."""


STORE_KIND = Kind("checkpoint", FORMAT_VERSION, "checkpoint", "delete it to start the stage afresh",
                  CheckpointError, legacy_keys=("key", "state"))


class Checkpoint:
    """One stage's checkpoint file; ``Checkpoint(None)`` checkpoints nothing. With ``resume=False`` the stage
    starts afresh: an existing file is not read (and is replaced by the stage's first checkpoint)."""

    def __init__(self, path: Path | None, every_s: float = 60.0, key: str = "", resume: bool = True):
        self.path = None if path is None else Path(path)
        self.every_s = every_s
        self.key = key
        self.resume = resume
        self._last = time.monotonic()

    def child(self, name: str) -> Checkpoint:
        """A checkpoint for a part of this stage (e.g. one option set), beside this one."""
        if self.path is None:
            return Checkpoint(None)
        return Checkpoint(self.path.with_name(f"{self.path.stem}.{name}{self.path.suffix}"), self.every_s, self.key,
                          self.resume)

    def due(self) -> bool:
        return self.path is not None and time.monotonic() - self._last >= self.every_s

    def save(self, tensors: dict[str, torch.Tensor], state: dict) -> None:
        if self.path is None:
            return
        write(self.path, STORE_KIND, tensors, {"key": self.key, "state": json.dumps(state)})
        self._last = time.monotonic()

    def load(self) -> tuple[dict[str, torch.Tensor], dict] | None:
        """The saved tensors and counters, or None when there is no checkpoint; raises ``CheckpointError`` for a
        file that cannot be resumed from (unreadable, of another format or dynamics, or another run's)."""
        if self.path is None or not self.resume or not self.path.exists():
            return None
        header = read_header(self.path, STORE_KIND)
        if header.metadata.get("key") != self.key:
            raise STORE_KIND.fail(self.path, "was written by another run configuration")
        try:
            state = json.loads(header.metadata.get("state", ""))
        except json.JSONDecodeError as err:
            raise STORE_KIND.fail(self.path, f"is corrupted: its state metadata is not JSON ({err})") from None
        if not isinstance(state, dict):
            raise STORE_KIND.fail(self.path, "is corrupted: its state metadata is not a JSON object")
        return read_tensors(header, STORE_KIND), state

    def clear(self) -> None:
        if self.path is not None:
            self.path.unlink(missing_ok=True)
