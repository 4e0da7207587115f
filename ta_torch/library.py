"""The option library on disk: what a library file holds and what a run expects of it (the file itself is
``ta_torch.store``'s: safetensors, never pickle, atomic writes, kind, format, dynamics and checksums checked).

A file holds, per tile type ``S`` and ``L`` (``options.OptionSet``):
- ``<kind>.nodes (R,)`` int32, the grid nodes it keeps (the live ones), and ``<kind>.v_true (R, G)`` float32, the
  options' true costs there;
- what greedy execution reads: ``<kind>.succ (R, G)`` successor values (value iteration), or for an airports
  library ``<kind>.fine (R_band, G)`` at ``<kind>.fine_nodes (R_band,)``, ``<kind>.coarse (R, G_c)`` and
  ``<kind>.parent (G,)``, or ``<kind>.q (R, G, 9)`` action costs (other learners);

all stored losslessly compressed (``store.write(compress=...)``), and string metadata: the format version, the
dynamics version (``sim.DYNAMICS_VERSION``), the grid spacing, the partition, the pseudo-reward, the learner, the
policy's form and the learning stats. Loading checks every one of them against the run, and every tensor's shape,
and refuses a mismatch with a message that names it. A value table is read, checked against its checksum and
decompressed the first time the run uses it. The default file name carries a hash of the defining metadata, so runs
that agree on it share one library and runs that differ (a changed simulator included) never collide.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict
from pathlib import Path

import torch

import ta_torch.sim
from ta_torch.domain import GridSpacing, live_nodes
from ta_torch.option_tables import ActionPolicy, AirportsPolicy, SuccessorPolicy, Table
from ta_torch.options import TILE_KINDS, OptionLibrary, OptionSet
from ta_torch.partition import Airports, Partition, PseudoReward
from ta_torch.sim import N_ACTIONS
from ta_torch.store import (
    Header,
    Kind,
    Reader,
    StoreError,
    checksums,
    content_checksums,
    parse_header,
    write,
)
from ta_torch.store import read_header as read_stored_header

# 3: successor values instead of action values, only the live nodes, compressed, read when first used;
# 2: written by ta_torch.store (kind, dynamics version, checksums)
FORMAT_VERSION = "3"
KEYS = ("format_version", "dynamics", "spacing", "partition", "pseudo_reward", "learner")
FORMS = {SuccessorPolicy.form: ("succ",), AirportsPolicy.form: ("fine", "coarse"), ActionPolicy.form: ("q",)}


class LibraryError(StoreError):
    """An option library file that cannot be used for this run; the message says why and what to do."""


STORE_KIND = Kind("library", FORMAT_VERSION, "option library",
                  "re-learn it (delete the file or set library.path elsewhere)", LibraryError,
                  legacy_keys=("spacing", "partition", "learner"))


def defining_metadata(spacing: GridSpacing, partition: Partition, pseudo: PseudoReward, learner: dict) -> dict:
    """The string metadata that defines a library (the safetensors header holds strings only)."""
    part = asdict(partition)
    if isinstance(partition, Airports):
        part["hierarchy"] = "airports"
    return {
        "format_version": FORMAT_VERSION,
        "dynamics": ta_torch.sim.DYNAMICS_VERSION,
        "spacing": json.dumps(asdict(spacing), sort_keys=True),
        "partition": json.dumps(part, sort_keys=True),
        "pseudo_reward": json.dumps(asdict(pseudo), sort_keys=True),
        "learner": json.dumps(learner, sort_keys=True),
    }


def library_name(meta: dict) -> str:
    digest = hashlib.sha256(json.dumps([meta[k] for k in KEYS]).encode()).hexdigest()[:12]
    partition = json.loads(meta["partition"])
    kind = "-airports" if partition.get("hierarchy") == "airports" else ""
    return f"options-{partition['n_u']}x{partition['n_h']}x{partition['n_v']}{kind}-{digest}.safetensors"


def library_tensors(library: OptionLibrary) -> dict[str, torch.Tensor]:
    """The tensors a library file holds (see the module docstring)."""
    tensors = {}
    for kind in TILE_KINDS:
        opts = library.sets[kind]
        tensors[f"{kind}.nodes"] = opts.v_true.nodes.to(torch.int32)
        tensors[f"{kind}.v_true"] = opts.v_true.values
        policy = opts.policy
        if isinstance(policy, AirportsPolicy):
            tensors[f"{kind}.fine"] = policy.fine.values
            tensors[f"{kind}.fine_nodes"] = policy.fine.nodes.to(torch.int32)
            tensors[f"{kind}.coarse"] = policy.coarse.values
            tensors[f"{kind}.parent"] = policy.parent
        else:
            name = FORMS[policy.form][0]
            tensors[f"{kind}.{name}"] = policy.tables()[name].values
    return tensors


def library_metadata(library: OptionLibrary) -> dict:
    """The metadata a library file holds besides the store's own: the defining metadata, the policy's form and the
    stats."""
    meta = defining_metadata(library.spacing, library.partition, library.pseudo, library.learner)
    meta["policy"] = library.sets[TILE_KINDS[0]].policy.form
    meta["stats"] = json.dumps(library.stats)
    return meta


def library_fingerprint(library: OptionLibrary | Header) -> str:
    """A digest of what defines a library *and* of this learned instance (its stats, which hold its learning times,
    and its tensors' content checksums), so that a model built from an earlier library of the same name is never
    used with a re-learned one. From a library file's header alone (no tensor is read), or from a library in memory
    (its ``fingerprint`` when it was read from or written to a file)."""
    if isinstance(library, Header):
        meta, sums = library.metadata, content_checksums(library)
    elif library.fingerprint is not None:
        return library.fingerprint
    else:
        meta, sums = library_metadata(library), checksums(library_tensors(library), cached=True)
    try:
        stats = json.dumps(json.loads(meta.get("stats", "{}")), sort_keys=True)
    except json.JSONDecodeError:
        stats = meta.get("stats")
    identity = {**{key: meta.get(key) for key in KEYS}, "stats": stats, "checksums": sums}
    return hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()[:16]


def _compressed(tensors: dict[str, torch.Tensor]) -> list[str]:
    return [name for name in tensors if not name.endswith(".parent")]


def save_library(library: OptionLibrary, path: Path, workers: int = 1) -> None:
    """Write the library (its value tables compressed, on ``workers`` threads) and set its ``fingerprint`` from the
    file written, and its ``path``."""
    tensors = library_tensors(library)
    write(Path(path), STORE_KIND, tensors, library_metadata(library), compress=_compressed(tensors), workers=workers)
    library.fingerprint, library.path = library_fingerprint(read_header(path)), Path(path)


def read_metadata(path: Path) -> dict:
    """The metadata of a library file, without reading its tensors (its structure checked, nothing else)."""
    return parse_header(path, STORE_KIND).metadata


def read_header(path: Path) -> Header:
    """The header of a current library file (kind, format, dynamics and checksums checked), without its tensors."""
    return read_stored_header(path, STORE_KIND)


def check_metadata(path: Path, found: dict, expected: dict) -> None:
    """Refuse a library whose defining metadata differs from the run's, naming the first mismatch."""
    for key in KEYS:
        if key not in found:
            raise STORE_KIND.fail(path, f"lacks the metadata key {key!r}; it was not written by ta_torch")
        if found[key] != expected[key]:
            why = "; it was written by another version of ta_torch" if key == "format_version" else ""
            raise STORE_KIND.fail(path, f"does not match this run: {key} is {found[key]} in the file but "
                                        f"{expected[key]} in the run{why}")


def _node_count(header: Header, name: str) -> int:
    _, shape = header.stored_as(name) if name in header.tensors else ("", ())
    return shape[0] if len(shape) == 1 else 0


def load_library(path: Path, spacing: GridSpacing, partition: Partition, pseudo: PseudoReward,
                 learner: dict, lazy: bool = True) -> OptionLibrary:
    """Load and validate a library; raises ``LibraryError`` for any file this run must not use.

    The header is checked at once (metadata, the tensors' shapes and dtypes) and the small node lists read; each
    value table is read, checked against its checksum and for NaN, and decompressed the first time it is used
    (``lazy=False``: all of them now).
    """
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
    form = header.metadata.get("policy")
    if form not in FORMS:
        raise STORE_KIND.fail(path, f"is corrupted: its policy metadata is {form!r}, not one of {', '.join(FORMS)}")
    if (form == AirportsPolicy.form) != isinstance(partition, Airports):
        raise STORE_KIND.fail(path, f"is corrupted: its policy is {form} but its partition is {partition.name}")
    reader = Reader(header, STORE_KIND)
    g = partition.n_cells
    sets = {}
    for kind in TILE_KINDS:
        grid = spacing.tile_grid(kind == "L")
        r = _node_count(header, f"{kind}.nodes")
        shapes = {f"{kind}.nodes": ((r,), torch.int32), f"{kind}.v_true": ((r, g), torch.float32)}
        if form == SuccessorPolicy.form:
            shapes[f"{kind}.succ"] = ((r, g), torch.float32)
        elif form == ActionPolicy.form:
            shapes[f"{kind}.q"] = ((r, g, N_ACTIONS), torch.float32)
        else:
            rb = _node_count(header, f"{kind}.fine_nodes")
            shapes.update({f"{kind}.fine_nodes": ((rb,), torch.int32), f"{kind}.fine": ((rb, g), torch.float32),
                           f"{kind}.coarse": ((r, partition.coarse().n_cells), torch.float32),
                           f"{kind}.parent": ((g,), torch.int64)})
        reader.check(shapes)
        nodes = _nodes(reader, f"{kind}.nodes", grid.n_nodes)
        if form != ActionPolicy.form and r != len(live_nodes(grid, kind == "L")):
            raise STORE_KIND.fail(path, f"is corrupted: tensor {kind}.nodes lists {r} nodes, not the "
                                        f"{len(live_nodes(grid, kind == 'L'))} live nodes of the grid")

        def table(name: str, rows: torch.Tensor, features: tuple[int, ...]) -> Table:
            return Table(rows, lambda out, name=name: reader.tensor(name, finite=True, out=out), features)

        if form == SuccessorPolicy.form:
            policy = SuccessorPolicy(grid, table(f"{kind}.succ", nodes, (g,)))
        elif form == ActionPolicy.form:
            policy = ActionPolicy(grid, table(f"{kind}.q", nodes, (g, N_ACTIONS)))
        else:
            parent = reader.tensor(f"{kind}.parent")
            if bool(((parent < 0) | (parent >= partition.coarse().n_cells)).any()):
                raise STORE_KIND.fail(path, f"is corrupted: tensor {kind}.parent names no coarse goal set")
            fine_nodes = _nodes(reader, f"{kind}.fine_nodes", grid.n_nodes)
            policy = AirportsPolicy(grid, table(f"{kind}.fine", fine_nodes, (g,)),
                                    table(f"{kind}.coarse", nodes, (partition.coarse().n_cells,)), parent)
        sets[kind] = OptionSet(kind, grid, policy, table(f"{kind}.v_true", nodes, (g,)))
    library = OptionLibrary(spacing, partition, pseudo, learner, sets, stats, library_fingerprint(header), path)
    if not lazy:
        for opts in sets.values():
            for t in opts.tables().values():
                t.padded  # noqa: B018 - reads and checks the table now
    return library


def _nodes(reader: Reader, name: str, n_nodes: int) -> torch.Tensor:
    nodes = reader.tensor(name).long()
    if len(nodes) and (int(nodes.min()) < 0 or int(nodes.max()) >= n_nodes or not bool((nodes.diff() > 0).all())):
        raise STORE_KIND.fail(reader.header.path, f"is corrupted: tensor {name} is not an ascending list of the "
                                                  f"grid's {n_nodes} nodes")
    return nodes


def library_bytes(path: Path) -> int:
    """Bytes a library file takes on disk."""
    return Path(path).stat().st_size


def load_library_file(path: Path) -> OptionLibrary:
    """Load a library with whatever grid, partition, pseudo-reward and learner its own metadata name (for tools that
    take any library, e.g. the benchmark); a run loads with ``load_library``, which checks them against the run."""
    meta = read_header(Path(path)).metadata
    try:
        spacing, pseudo = (cls(**json.loads(meta[key])) for cls, key in (
            (GridSpacing, "spacing"), (PseudoReward, "pseudo_reward")))
        part = json.loads(meta["partition"])
        partition = Airports(**{k: v for k, v in part.items() if k != "hierarchy"}) if part.pop(
            "hierarchy", None) == "airports" else Partition(**part)
        learner = json.loads(meta["learner"])
    except (KeyError, TypeError, AttributeError, json.JSONDecodeError) as err:
        raise STORE_KIND.fail(Path(path), f"has unreadable defining metadata ({err})") from None
    return load_library(path, spacing, partition, pseudo, learner)
