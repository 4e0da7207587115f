"""Track-independent option models: every option's outcome from every entry node of a tile context.

An option's outcome from an entry state (in its tile's option frame) depends only on the tile's *context*:
its type (a right turn is a mirrored left turn) and what follows it (a straight, a turn the same way or the
other way, or the finish). There are 8 contexts (``CONTEXTS``), so the abstract model of *every* track is
read from 8 tables. Each table is built once per option library and reused by every tile and every track,
the way the options themselves are.

A context's table runs all G options from each node of its **entry band** (see ``entry_band``), plus the
start node. The entry band holds the grid nodes a car can snap to one step past the previous tile's exit
edge: ``0 <= x <= v cos h``, ``|y| <= 0.5``, ``|h| < 90 deg`` and ``v > 0``, in the entry frame. For each
(entry node, option) the table keeps:
- whether the option finished the track, failed (was cut off), or was skipped: not run at all, because
  its true cost from there is at least the step limit or ``prune_margin`` prunes it;
- the goal cell it ended in;
- its end state.
A state outside the band is simulated when first met and added to the table in memory. That happens, for
example, under ``snap_cells > 1``, where double rounding can move a node.

Files: ``<dir>/<context>.safetensors``, written and checked by ``ta_torch.store`` (format, dynamics version,
checksums). The metadata also hold the context, the library's fingerprint and the settings the outcomes depend
on. A file that does not match the run is refused with a message that names the mismatch; it is never
overwritten.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import torch

from ta_torch import sim, store
from ta_torch.frames import TrackFrames
from ta_torch.grid import UniformGrid
from ta_torch.library import KEYS, library_metadata, library_tensors
from ta_torch.options import OptionExecutor, OptionLibrary, run_options
from ta_torch.track import START_X, make_track

# 5: options never speed up straight on into a wall from a stop; 4: written by ta_torch.store (kind, dynamics
# version, checksums); 3: options not run from an entry (hopeless, pruned) are stored as skipped; float64 snapping
FORMAT_VERSION = "5"
CONTEXTS = ("SS", "SL", "SR", "SF", "LS", "LL", "LR", "LF")
_SWAP = str.maketrans("LR", "RL")
_CARS_PER_BATCH = 300_000  # option runs simulated at once while building a table


class OptionModelError(store.StoreError):
    """An option-model file that cannot be used for this run; the message says why and what to do."""


STORE_KIND = store.Kind("option_model", FORMAT_VERSION, "option model", "delete {parent} to rebuild the option model",
                        OptionModelError, legacy_keys=("context", "library", "settings"))


def tile_context(tiles: str, k: int) -> str:
    """Tile ``k`` and its successor (``F``: the finish) as seen from ``k``'s option frame, e.g. ``"LS"``."""
    pair = tiles[k] + (tiles[k + 1] if k + 1 < len(tiles) else "F")
    return pair.translate(_SWAP) if pair[0] == "R" else pair


def track_contexts(tiles: str) -> list[str]:
    """The distinct contexts of a track's tiles, in ``CONTEXTS`` order."""
    used = {tile_context(tiles, k) for k in range(len(tiles))}
    return [c for c in CONTEXTS if c in used]


@dataclass(frozen=True)
class ModelSettings:
    """What an option's simulated outcome depends on, besides the library and the context.

    Attributes:
        option_step_limit: an option still running after this many steps is cut off and fails.
        stuck_slack: an option still running this many steps after its true cost predicts is cut off too.
        prune_margin: options slower than the fastest by more than this (steps) are not run (None: run all).
        snap_cells: entry states sit on every ``snap_cells``-th grid node in x and y.
    """

    option_step_limit: int = 100
    stuck_slack: int = 10
    prune_margin: float | None = None
    snap_cells: int = 1

    def digest(self) -> str:
        return hashlib.sha256(json.dumps(asdict(self), sort_keys=True).encode()).hexdigest()[:12]


def snap(local: torch.Tensor, grid: UniformGrid, cells: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    """Option-frame states ``(N, 4)`` -> the nearest grid nodes' states (positions on every ``cells``-th node)
    and their flat node index (the key)."""
    idx = [torch.round((local[:, d] - grid.low[d]) / grid.spacing[d]).long() for d in range(4)]
    idx[0], idx[1] = torch.round(idx[0] / cells).long() * cells, torch.round(idx[1] / cells).long() * cells
    idx[0], idx[1] = idx[0].clamp(0, grid.size[0] - 1), idx[1].clamp(0, grid.size[1] - 1)
    idx[2] = torch.remainder(idx[2], grid.size[2])
    key = ((idx[0] * grid.size[1] + idx[1]) * grid.size[2] + idx[2]) * grid.size[3] + idx[3]
    snapped = local.clone()
    snapped[:, 0] = grid.low[0] + idx[0].to(local.dtype) * grid.spacing[0]  # float64 like the states, not
    snapped[:, 1] = grid.low[1] + idx[1].to(local.dtype) * grid.spacing[1]  # torch's float32 default
    return snapped, key


def entry_band(grid: UniformGrid, cells: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    """Every snapped state a car can enter a tile with, and the start state: ``(n, 4)`` states, ``(n,)`` keys.

    A car that crossed the previous exit edge this step, with heading ``h`` and speed ``v`` after the step,
    is at most ``v cos h`` past it: its node lies at most half a cell beyond that.
    """
    nodes = grid.node_coords()
    x, y, h, v = nodes.unbind(1)
    reach = v * torch.cos(h) + cells * grid.spacing[0] / 2 + 1e-9
    band = (x <= reach) & (y.abs() <= 0.5 + 1e-9) & (h.abs() <= math.pi / 2 + 1e-9) & (v > grid.spacing[3] / 2)
    start = torch.tensor([[START_X, 0.0, 0.0, 0.0]], dtype=nodes.dtype)
    local, key = snap(torch.cat([nodes[band], start]), grid, cells)
    key, first = first_of_each(key)
    return local[first], key


class _Rows:
    """A growable table of named row tensors keyed by a long key; appends cost O(1) amortised."""

    def __init__(self):
        self.keys = torch.empty(0, dtype=torch.long)
        self.columns: dict[str, torch.Tensor] = {}
        self._sorted, self._order = self.keys, self.keys

    def __len__(self) -> int:
        return len(self.keys)

    def append(self, keys: torch.Tensor, rows: dict[str, torch.Tensor]) -> None:
        n_old, n_new = len(self.keys), len(keys)
        for name, value in rows.items():
            store = self.columns.get(name)
            if store is None or store.shape[0] < n_old + n_new:
                grown = value.new_empty((max(2 * (n_old + n_new), 64), *value.shape[1:]))
                if store is not None:
                    grown[:n_old] = store[:n_old]
                self.columns[name] = store = grown
            store[n_old:n_old + n_new] = value
        self.keys = torch.cat([self.keys, keys])
        self._sorted, self._order = torch.sort(self.keys)

    def find(self, keys: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Row positions of ``keys`` and whether each is present."""
        if len(self.keys) == 0:
            return torch.zeros_like(keys), torch.zeros_like(keys, dtype=torch.bool)
        at = torch.searchsorted(self._sorted, keys).clamp(max=len(self.keys) - 1)
        return self._order[at], self._sorted[at] == keys

    def get(self, name: str, pos: torch.Tensor) -> torch.Tensor:
        return self.columns[name].index_select(0, pos)

    def export(self) -> dict[str, torch.Tensor]:
        return {"keys": self.keys, **{k: v[:len(self.keys)].contiguous() for k, v in self.columns.items()}}


class ContextModel:
    """The outcome table of one context: a two-tile track (one tile before the finish) standing in for every tile
    of that context, and every option's outcome from each entry state seen so far."""

    COLUMNS = ("finished", "failed", "skipped", "cell", "end")

    def __init__(self, context: str, library: OptionLibrary, settings: ModelSettings):
        if context not in CONTEXTS:
            raise OptionModelError(f"unknown tile context {context!r}; the contexts are {', '.join(CONTEXTS)}")
        self.context = context
        self.settings = settings
        self.n_goals = library.n_goals
        self.track = make_track(context.rstrip("F"), closed=False)
        self.frames = TrackFrames(self.track)
        self.executor = OptionExecutor(library, self.frames)
        self.grid = library.sets[context[0]].grid
        self.next_set = library.sets["S" if context[1] == "S" else "L"]  # the next tile's options (unused for "F")
        self.outcomes = _Rows()
        self._onward = _Rows()  # (G, G) true costs of every option from each outcome, filled on demand
        self.online = 0  # entry states simulated on demand (not in the stored table)

    def simulate(self, local: torch.Tensor) -> dict[str, torch.Tensor]:
        """Run every option from option-frame states ``(n, 4)`` in tile 0: ``finished, failed, skipped (n, G)``,
        ``cell (n, G)`` and ``end (n, G, 4)`` (world states of the context's track)."""
        n, g, cfg = local.shape[0], self.n_goals, self.settings
        start = self.frames.to_world(local, torch.zeros(n, dtype=torch.long))
        # An option is expected to take V_g(s) steps (its true cost); on the track it can take longer only when it
        # lands past its exit outside the next tile and crashes there, again and again. Cut it off after
        # ``stuck_slack`` steps more than expected (and never later than the step limit). Options expected to take the
        # step limit or more, and those more than ``prune_margin`` steps slower here than the fastest, are not run:
        # they are stored as skipped from this state.
        costs = self.executor.true_costs(start, torch.zeros(n, dtype=torch.long))
        expected = costs.reshape(-1)
        limit = (expected.ceil() + cfg.stuck_slack).clamp(max=cfg.option_step_limit)
        hopeless = expected >= cfg.option_step_limit
        if cfg.prune_margin is not None:
            hopeless |= (costs > costs.amin(1, keepdim=True) + cfg.prune_margin).reshape(-1)
        limit = torch.where(hopeless, 0, limit).long()
        tile = torch.zeros(n * g, dtype=torch.long)
        goal = torch.arange(g).repeat(n)
        ran = run_options(self.executor, start.repeat_interleave(g, 0), tile, goal, limit)
        cell = self.executor.exit_cell(ran.state, tile)
        return {"finished": ran.finished.view(n, g), "failed": ran.failed.view(n, g), "skipped": hopeless.view(n, g),
                "cell": cell.view(n, g), "end": ran.state.view(n, g, 4)}

    def add(self, local: torch.Tensor, key: torch.Tensor, batch: int = _CARS_PER_BATCH) -> None:
        """Simulate and store the outcomes of states ``(n, 4)`` with distinct keys not yet in the table."""
        step = max(1, batch // self.n_goals)
        for i in range(0, len(key), step):  # a loop over batches of entry states, each batched over all options
            self.outcomes.append(key[i:i + step], self.simulate(local[i:i + step]))

    def lookup(self, local: torch.Tensor, key: torch.Tensor) -> dict[str, torch.Tensor]:
        """Outcomes from snapped option-frame states ``(n, 4)`` with keys ``(n,)``: ``finished, failed,
        skipped, cell (n, G)``, ``next (n, G, 4)`` (the next tile's option frame) and ``pos (n,)``, the rows to pass to
        ``onward``."""
        pos, found = self.outcomes.find(key)
        if not bool(found.all()):
            new = (~found).nonzero().flatten()
            _, first = first_of_each(key[new])
            self.online += len(first)
            self.add(local[new[first]], key[new[first]])
            pos, found = self.outcomes.find(key)
        out = {name: self.outcomes.get(name, pos) for name in self.COLUMNS}
        n, g = key.shape[0], self.n_goals
        end = out.pop("end").reshape(n * g, 4)
        nxt_tile = torch.full((n * g,), min(1, self.track.n_tiles - 1), dtype=torch.long)
        out["next"] = self.frames.to_local(end, nxt_tile).view(n, g, 4)
        out["pos"] = pos
        return out

    def onward(self, pos: torch.Tensor) -> torch.Tensor:
        """``(n, G, G)``: every option's true cost from each outcome of rows ``pos`` (``inf`` where the option
        does not go on into the next tile). Computed once per row and kept for the rest of the run."""
        rows, found = self._onward.find(pos)
        if not bool(found.all()):
            new = torch.unique(pos[~found])
            going = going_on({c: self.outcomes.get(c, new) for c in ("finished", "failed", "skipped")}).reshape(-1)
            onward = torch.full((len(new) * self.n_goals, self.n_goals), float("inf"))
            if self.track.n_tiles > 1 and bool(going.any()):
                end = self.outcomes.get("end", new).reshape(-1, 4)[going]
                local = self.frames.to_local(end, torch.ones(len(end), dtype=torch.long))
                onward[going] = self.next_set.true_costs_all_goals(local)
            self._onward.append(new, {"onward": onward.view(len(new), self.n_goals, self.n_goals)})
            rows, found = self._onward.find(pos)
        return self._onward.get("onward", rows)

    # -- files --------------------------------------------------------------------------------------------

    def save(self, path: Path, fingerprint: str, stats: dict) -> None:
        meta = {"context": self.context, "library": fingerprint,
                "settings": json.dumps(asdict(self.settings), sort_keys=True), "stats": json.dumps(stats)}
        store.write(Path(path), STORE_KIND, self.outcomes.export(), meta)

    @classmethod
    def load(cls, path: Path, context: str, library: OptionLibrary, fingerprint: str,
             settings: ModelSettings) -> tuple[ContextModel, dict]:
        """Load and validate a table; raises ``OptionModelError`` for a file this run must not use."""
        path = Path(path)
        expected = {"context": context, "library": fingerprint,
                    "settings": json.dumps(asdict(settings), sort_keys=True)}
        header = store.read_header(path, STORE_KIND)
        meta = header.metadata
        for key, want in expected.items():
            if meta.get(key) != want:
                what = "the option library it was built from" if key == "library" else key
                raise STORE_KIND.fail(path, f"does not match this run: {what} is {meta.get(key)!r} in the file but "
                                            f"{want!r} in the run")
        keys = header.tensors.get("keys")
        n, g = (keys.shape[0] if keys is not None and len(keys.shape) == 1 else 0), library.n_goals
        shapes = {"keys": ((n,), torch.long), "finished": ((n, g), torch.bool), "failed": ((n, g), torch.bool),
                  "skipped": ((n, g), torch.bool), "cell": ((n, g), torch.long), "end": ((n, g, 4), torch.float64)}
        tensors = store.read_tensors(header, STORE_KIND, shapes, finite=("end",))
        model = cls(context, library, settings)
        model.outcomes.append(tensors["keys"], {c: tensors[c] for c in cls.COLUMNS})
        try:
            stats = json.loads(meta.get("stats", "{}"))
        except json.JSONDecodeError:
            stats = {}
        return model, stats if isinstance(stats, dict) else {}


def going_on(out: dict[str, torch.Tensor]) -> torch.Tensor:
    """Options that went on into the next tile: neither finished, failed nor skipped."""
    return ~out["finished"] & ~out["failed"] & ~out["skipped"]


def library_fingerprint(library: OptionLibrary | store.Header) -> str:
    """A digest of what defines a library *and* of this learned instance (its stats, which hold its learning times,
    and its tensors' checksums), so that a model built from an earlier library of the same name is never used with
    a re-learned one. From a library in memory or from a library file's header alone (no tensor is read)."""
    if isinstance(library, store.Header):
        meta, sums = library.metadata, library.checksums
    else:
        meta, sums = library_metadata(library), store.checksums(library_tensors(library), cached=True)
    try:
        stats = json.dumps(json.loads(meta.get("stats", "{}")), sort_keys=True)
    except json.JSONDecodeError:
        stats = meta.get("stats")
    identity = {**{key: meta.get(key) for key in KEYS}, "stats": stats, "checksums": sums}
    return hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()[:16]


def model_dir(library_path: Path, library: OptionLibrary, settings: ModelSettings) -> Path:
    """Where a library's option model lives: beside the library file, named by the library's fingerprint, the
    settings, the table format and the dynamics version (a re-learned library, other settings, a new format or a
    changed simulator get a directory of their own)."""
    library_path = Path(library_path)
    key = f"{FORMAT_VERSION}:{sim.DYNAMICS_VERSION}:{library_fingerprint(library)}:{settings.digest()}"
    digest = hashlib.sha256(key.encode()).hexdigest()[:12]
    return library_path.parent / f"{library_path.stem}.model-{digest}"


def obtain_model(directory: Path, library: OptionLibrary, settings: ModelSettings, contexts,
                 log=lambda msg: None) -> tuple[dict[str, ContextModel], dict]:
    """Load the tables of ``contexts`` from ``directory``, building (and saving) the missing ones.

    Returns the tables and a summary: which contexts were built and loaded, and the CPU and wall seconds the
    tables took to build (recorded in each file, so a loaded table still reports its cost).
    """
    directory = Path(directory)
    fingerprint = library_fingerprint(library)
    models, built, loaded = {}, [], []
    cpu, wall = 0.0, 0.0
    for context in contexts:
        path = directory / f"{context}.safetensors"
        if path.exists():
            models[context], stats = ContextModel.load(path, context, library, fingerprint, settings)
            loaded.append(context)
        else:
            cpu0, wall0 = time.process_time(), time.perf_counter()
            model = ContextModel(context, library, settings)
            local, key = entry_band(model.grid, settings.snap_cells)
            model.add(local, key)
            stats = {"cpu_s": time.process_time() - cpu0, "wall_s": time.perf_counter() - wall0,
                     "entries": len(key)}
            model.save(path, fingerprint, stats)
            models[context] = model
            built.append(context)
            log(f"option model {context}: {len(key)} entry states x {library.n_goals} options in "
                f"{stats['cpu_s']:.1f} s CPU, saved to {path}")
        cpu += float(stats.get("cpu_s", 0.0))
        wall += float(stats.get("wall_s", 0.0))
    return models, {"dir": str(directory), "built": built, "loaded": loaded, "cpu_s": cpu, "wall_s": wall}


def first_of_each(key: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Distinct keys and the index of the first occurrence of each."""
    unique, inverse = torch.unique(key, return_inverse=True)
    first = torch.full((len(unique),), len(key), dtype=torch.long).scatter_reduce_(
        0, inverse, torch.arange(len(key)), reduce="amin")
    return unique, first


__all__ = [
    "CONTEXTS",
    "ContextModel",
    "ModelSettings",
    "OptionModelError",
    "entry_band",
    "first_of_each",
    "going_on",
    "library_fingerprint",
    "model_dir",
    "obtain_model",
    "snap",
    "tile_context",
    "track_contexts",
]
