"""Periodic checkpoints of long learning stages, so that a killed run resumes where it stopped.

A checkpoint is a safetensors file (never pickle): the stage's tensors plus a JSON header holding its
counters and the key of the run that wrote it. It is written atomically every ``every_s`` seconds and
removed when the stage ends. The file lives under ``checkpoint.dir`` in a folder named by a hash of the
run's config (minus what does not change results: output paths, logging, figures), so rerunning the same
command finds it whatever its output directory.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from ta_torch.io import atomic_write


class CheckpointError(ValueError):
    pass


class Checkpoint:
    """One stage's checkpoint file; ``Checkpoint(None)`` checkpoints nothing."""

    def __init__(self, path: Path | None, every_s: float = 60.0, key: str = ""):
        self.path = None if path is None else Path(path)
        self.every_s = every_s
        self.key = key
        self._last = time.monotonic()

    def child(self, name: str) -> Checkpoint:
        """A checkpoint for a part of this stage (e.g. one option set), beside this one."""
        if self.path is None:
            return Checkpoint(None)
        return Checkpoint(self.path.with_name(f"{self.path.stem}.{name}{self.path.suffix}"), self.every_s, self.key)

    def due(self) -> bool:
        return self.path is not None and time.monotonic() - self._last >= self.every_s

    def save(self, tensors: dict[str, torch.Tensor], state: dict) -> None:
        if self.path is None:
            return
        meta = {"key": self.key, "state": json.dumps(state)}
        tensors = {k: v.contiguous() for k, v in tensors.items()}
        atomic_write(self.path, lambda tmp: save_file(tensors, str(tmp), metadata=meta))
        self._last = time.monotonic()

    def load(self) -> tuple[dict[str, torch.Tensor], dict] | None:
        """The saved tensors and counters, or None when there is no checkpoint (or it is another run's)."""
        if self.path is None or not self.path.exists():
            return None
        try:
            tensors = load_file(str(self.path))
            with open(self.path, "rb") as f:
                n = int.from_bytes(f.read(8), "little")
                meta = json.loads(f.read(n)).get("__metadata__", {})
            state = json.loads(meta["state"])
        except (SafetensorError, OSError, KeyError, ValueError) as err:
            raise CheckpointError(
                f"checkpoint {self.path} is unreadable ({err}); delete it to start the stage afresh") from None
        if meta.get("key") != self.key:
            raise CheckpointError(f"checkpoint {self.path} was written by another run configuration; delete it")
        return tensors, state

    def clear(self) -> None:
        if self.path is not None:
            self.path.unlink(missing_ok=True)

