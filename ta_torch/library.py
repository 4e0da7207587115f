"""The option library on disk: what a library file holds and what a run expects of it (the file itself is
``ta_torch.store``'s: safetensors, never pickle, atomic writes, kind, format, dynamics and checksums checked).

A file holds ``S.q, S.v_true, L.q, L.v_true`` and string metadata: the format version, the dynamics version
(``sim.DYNAMICS_VERSION``), the grid spacing, the partition, the pseudo-reward, the learner and the learning
stats. Loading checks every one of them against the run and refuses a mismatch with a message that names it.
The default file name carries a hash of that metadata, so runs that agree on it share one library and runs that
differ (a changed simulator included) never collide.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict
from pathlib import Path

import torch

from ta_torch import sim, store
from ta_torch.domain import GridSpacing
from ta_torch.options import TILE_KINDS, OptionLibrary, OptionSet
from ta_torch.partition import Partition, PseudoReward

FORMAT_VERSION = "2"  # 2: written by ta_torch.store (kind, dynamics version, checksums)
KEYS = ("format_version", "dynamics", "spacing", "partition", "pseudo_reward", "learner")


class LibraryError(store.StoreError):
    """An option library file that cannot be used for this run; the message says why and what to do."""


STORE_KIND = store.Kind("library", FORMAT_VERSION, "option library",
                        "re-learn it (delete the file or set library.path elsewhere)", LibraryError,
                        legacy_keys=("spacing", "partition", "learner"))


def defining_metadata(spacing: GridSpacing, partition: Partition, pseudo: PseudoReward, learner: dict) -> dict:
    """The string metadata that defines a library (the safetensors header holds strings only)."""
    return {
        "format_version": FORMAT_VERSION,
        "dynamics": sim.DYNAMICS_VERSION,
        "spacing": json.dumps(asdict(spacing), sort_keys=True),
        "partition": json.dumps(asdict(partition), sort_keys=True),
        "pseudo_reward": json.dumps(asdict(pseudo), sort_keys=True),
        "learner": json.dumps(learner, sort_keys=True),
    }


def library_name(meta: dict) -> str:
    digest = hashlib.sha256(json.dumps([meta[k] for k in KEYS]).encode()).hexdigest()[:12]
    partition = json.loads(meta["partition"])
    return f"options-{partition['n_u']}x{partition['n_h']}x{partition['n_v']}-{digest}.safetensors"


def library_tensors(library: OptionLibrary) -> dict[str, torch.Tensor]:
    """The tensors a library file holds: ``<kind>.q (G, M, 9)`` and ``<kind>.v_true (G, M)``, float32."""
    tensors = {}
    for kind in TILE_KINDS:
        tensors[f"{kind}.q"] = library.sets[kind].q
        tensors[f"{kind}.v_true"] = library.sets[kind].v_true
    return tensors


def library_metadata(library: OptionLibrary) -> dict:
    """The metadata a library file holds besides the store's own: the defining metadata and the stats."""
    meta = defining_metadata(library.spacing, library.partition, library.pseudo, library.learner)
    meta["stats"] = json.dumps(library.stats)
    return meta


def save_library(library: OptionLibrary, path: Path) -> None:
    store.write(Path(path), STORE_KIND, library_tensors(library), library_metadata(library))


def read_metadata(path: Path) -> dict:
    """The metadata of a library file, without reading its tensors (its structure checked, nothing else)."""
    return store.parse_header(path, STORE_KIND).metadata


def read_header(path: Path) -> store.Header:
    """The header of a current library file (kind, format, dynamics and checksums checked), without its tensors."""
    return store.read_header(path, STORE_KIND)


def check_metadata(path: Path, found: dict, expected: dict) -> None:
    """Refuse a library whose defining metadata differs from the run's, naming the first mismatch."""
    for key in KEYS:
        if key not in found:
            raise STORE_KIND.fail(path, f"lacks the metadata key {key!r}; it was not written by ta_torch")
        if found[key] != expected[key]:
            why = "; it was written by another version of ta_torch" if key == "format_version" else ""
            raise STORE_KIND.fail(path, f"does not match this run: {key} is {found[key]} in the file but "
                                        f"{expected[key]} in the run{why}")


def load_library(path: Path, spacing: GridSpacing, partition: Partition, pseudo: PseudoReward,
                 learner: dict) -> OptionLibrary:
    """Load and validate a library; raises ``LibraryError`` for any file this run must not use."""
    path = Path(path)
    expected = defining_metadata(spacing, partition, pseudo, learner)
    header = read_header(path)
    check_metadata(path, header.metadata, expected)
    try:
        stats = json.loads(header.metadata.get("stats", "{}"))
    except json.JSONDecodeError:
        stats = None
    if not isinstance(stats, dict):
        raise STORE_KIND.fail(path, "is corrupted: its stats metadata is not a JSON object")
    g = partition.n_cells
    grids = {kind: spacing.tile_grid(kind == "L") for kind in TILE_KINDS}
    shapes = {}
    for kind in TILE_KINDS:
        shapes[f"{kind}.q"] = ((g, grids[kind].n_nodes, 9), torch.float32)
        shapes[f"{kind}.v_true"] = ((g, grids[kind].n_nodes), torch.float32)
    tensors = store.read_tensors(header, STORE_KIND, shapes, finite=shapes)
    sets = {kind: OptionSet(kind, tensors[f"{kind}.q"], tensors[f"{kind}.v_true"], grids[kind]) for kind in TILE_KINDS}
    return OptionLibrary(spacing, partition, pseudo, learner, sets, stats)


def load_library_file(path: Path) -> OptionLibrary:
    """Load a library with whatever grid, partition, pseudo-reward and learner its own metadata name (for tools that
    take any library, e.g. the benchmark); a run loads with ``load_library``, which checks them against the run."""
    meta = read_header(Path(path)).metadata
    try:
        spacing, partition, pseudo = (cls(**json.loads(meta[key])) for cls, key in (
            (GridSpacing, "spacing"), (Partition, "partition"), (PseudoReward, "pseudo_reward")))
        learner = json.loads(meta["learner"])
    except (KeyError, TypeError, json.JSONDecodeError) as err:
        raise STORE_KIND.fail(Path(path), f"has unreadable defining metadata ({err})") from None
    return load_library(path, spacing, partition, pseudo, learner)
