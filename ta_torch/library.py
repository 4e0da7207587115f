"""The option library on disk: safetensors (never pickle) with the metadata that defines it.

A file holds ``S.q, S.v_true, L.q, L.v_true`` and string metadata: the format version, the dynamics
constants, the grid spacing, the partition, the pseudo-reward and the learner. Loading checks every one of
them against the run and refuses a mismatch with a message that names it. The default file name carries a
hash of that metadata, so runs that agree on it share one library and runs that differ never collide.
Writes are atomic (temporary file, then rename).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict
from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from ta_torch.domain import GridSpacing
from ta_torch.io import atomic_write
from ta_torch.options import TILE_KINDS, OptionLibrary, OptionSet
from ta_torch.partition import Partition, PseudoReward
from ta_torch.sim import DYNAMICS

FORMAT_VERSION = "1"
KEYS = ("format_version", "dynamics", "spacing", "partition", "pseudo_reward", "learner")


class LibraryError(ValueError):
    """An option library file that cannot be used for this run; the message says why and what to do."""


def defining_metadata(spacing: GridSpacing, partition: Partition, pseudo: PseudoReward, learner: dict) -> dict:
    """The string metadata that defines a library (the safetensors header holds strings only)."""
    return {
        "format_version": FORMAT_VERSION,
        "dynamics": json.dumps(DYNAMICS, sort_keys=True),
        "spacing": json.dumps(asdict(spacing), sort_keys=True),
        "partition": json.dumps(asdict(partition), sort_keys=True),
        "pseudo_reward": json.dumps(asdict(pseudo), sort_keys=True),
        "learner": json.dumps(learner, sort_keys=True),
    }


def library_name(meta: dict) -> str:
    digest = hashlib.sha256(json.dumps([meta[k] for k in KEYS]).encode()).hexdigest()[:12]
    partition = json.loads(meta["partition"])
    return f"options-{partition['n_u']}x{partition['n_h']}x{partition['n_v']}-{digest}.safetensors"


def save_library(library: OptionLibrary, path: Path) -> None:
    meta = defining_metadata(library.spacing, library.partition, library.pseudo, library.learner)
    meta["stats"] = json.dumps(library.stats)
    tensors = {}
    for kind in TILE_KINDS:
        tensors[f"{kind}.q"] = library.sets[kind].q.contiguous()
        tensors[f"{kind}.v_true"] = library.sets[kind].v_true.contiguous()
    atomic_write(Path(path), lambda tmp: save_file(tensors, str(tmp), metadata=meta))


def read_metadata(path: Path) -> dict:
    """The header of a library file, without reading its tensors."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            head = f.read(8)
            if len(head) < 8:
                raise LibraryError(f"option library {path} is truncated (shorter than its 8-byte header length)")
            n = int.from_bytes(head, "little")
            if n <= 0 or n > 100_000_000 or n > path.stat().st_size - 8:
                raise LibraryError(f"option library {path} is truncated or not a safetensors file (header length {n})")
            header = json.loads(f.read(n))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise LibraryError(f"option library {path} is corrupted: its header is not valid JSON ({err})") from None
    if not isinstance(header, dict):
        raise LibraryError(f"option library {path} is not a safetensors file: its header is JSON "
                           f"{type(header).__name__}, not an object")
    meta = header.get("__metadata__")
    if not isinstance(meta, dict):
        raise LibraryError(f"option library {path} has no ta_torch metadata; it was not written by ta_torch")
    return meta


def check_metadata(path: Path, found: dict, expected: dict) -> None:
    """Refuse a library whose defining metadata differs from the run's, naming the first mismatch."""
    for key in KEYS:
        if key not in found:
            raise LibraryError(f"option library {path} lacks the metadata key {key!r}; it was not written by ta_torch")
        if found[key] != expected[key]:
            hint = ("re-learn it (delete the file or set library.path elsewhere)" if key != "format_version"
                    else "it was written by another version of ta_torch; re-learn it")
            raise LibraryError(
                f"option library {path} does not match this run: {key} is {found[key]} in the file but "
                f"{expected[key]} in the run; {hint}"
            )


def load_library(path: Path, spacing: GridSpacing, partition: Partition, pseudo: PseudoReward,
                 learner: dict) -> OptionLibrary:
    """Load and validate a library; raises ``LibraryError`` for any file this run must not use."""
    path = Path(path)
    expected = defining_metadata(spacing, partition, pseudo, learner)
    meta = read_metadata(path)
    check_metadata(path, meta, expected)
    try:
        tensors = load_file(str(path))
    except (SafetensorError, OSError, RuntimeError) as err:
        raise LibraryError(f"option library {path} is truncated or corrupted: {err}") from None
    sets = {}
    g = partition.n_cells
    for kind in TILE_KINDS:
        grid = spacing.tile_grid(kind == "L")
        shapes = {"q": (g, grid.n_nodes, 9), "v_true": (g, grid.n_nodes)}
        for name, shape in shapes.items():
            t = tensors.get(f"{kind}.{name}")
            if t is None or tuple(t.shape) != shape or t.dtype != torch.float32:
                got = None if t is None else (tuple(t.shape), str(t.dtype))
                raise LibraryError(f"option library {path}: tensor {kind}.{name} should be float32 {shape}, got {got}")
            if not bool(torch.isfinite(t).all()):
                raise LibraryError(f"option library {path}: tensor {kind}.{name} holds NaN or infinite values")
        sets[kind] = OptionSet(kind, tensors[f"{kind}.q"], tensors[f"{kind}.v_true"], grid)
    try:
        stats = json.loads(meta.get("stats", "{}"))
    except json.JSONDecodeError:
        stats = None
    if not isinstance(stats, dict):
        raise LibraryError(f"option library {path} is corrupted: its stats metadata is not a JSON object")
    return OptionLibrary(spacing, partition, pseudo, learner, sets, stats)
