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
- ``code``: whether the option went on into the next tile, finished the track, failed (was cut off), or was
  skipped: not run at all, because its true cost from there is at least the step limit or ``prune_margin``
  prunes it;
- ``cell``: the goal cell it ended in;
- ``steps``: the steps it took (to its end, its cut-off, or 0 when skipped);
- its end state in the next tile's option frame (``next``): the nearest grid node (``next_key``, which also gives
  the exact heading and speed) and the offset of the position from it (``next_offset``, float32 metres rounded
  toward zero: within 2e-9 m, and the nearest node stays the nearest).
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
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import torch

import ta_torch.sim
from ta_torch.executor import OptionExecutor, run_options
from ta_torch.frames import TrackFrames
from ta_torch.library import library_fingerprint
from ta_torch.model_keys import (
    Rows,
    cell_dtype,
    decode_corners,
    decode_state,
    encode_state,
    entry_band,
    first_of_each,
)
from ta_torch.options import OptionLibrary
from ta_torch.sim import SPEED_STEP, STRAIGHT_ON
from ta_torch.store import Kind, StoreError, read_header, read_tensors, write
from ta_torch.threads import map_workers, single_threaded_ops
from ta_torch.track import exit_frame, make_track, tile_margin

# 7: the steps each run took; the band holds every interpolation corner of an entry state; 6: one outcome code, end
# states as the next tile's node and an offset, compressed; 5: options never speed up straight on into a wall from a
# stop; 4: written by ta_torch.store (kind, dynamics version, checksums); 3: options not run from an entry (hopeless,
# pruned) are stored as skipped; float64 snapping
FORMAT_VERSION = "7"
GOING, FINISHED, FAILED, SKIPPED = 0, 1, 2, 3  # outcome codes
CONTEXTS = ("SS", "SL", "SR", "SF", "LS", "LL", "LR", "LF")
_SWAP = str.maketrans("LR", "RL")
_CARS_PER_BATCH = 300_000  # option runs simulated at once while building a table


class OptionModelError(StoreError):
    """An option-model file that cannot be used for this run; the message says why and what to do."""


STORE_KIND = Kind("option_model", FORMAT_VERSION, "option model", "delete {parent} to rebuild the option model",
                  OptionModelError, legacy_keys=("context", "library", "settings"))


def tile_context(tiles: str, k: int) -> str:
    """Tile ``k`` and its successor (``F``: the finish) as seen from ``k``'s option frame, e.g. ``"LS"``."""
    pair = tiles[k] + (tiles[k + 1] if k + 1 < len(tiles) else "F")
    return pair.translate(_SWAP) if pair[0] == "R" else pair


def next_mirrored(tiles: str, k: int) -> bool:
    """Whether tile ``k``'s context table holds its end states in the next tile's frame mirrored: a right turn
    followed by a straight is read from the mirrored context (``RS`` from ``LS``), where the next straight's frame
    is not mirrored with it, so the real end state is ``(x, -y, -h, v)`` of the table's. (A right turn followed by a
    turn is mirrored with it, and the two mirrorings cancel.)"""
    return tiles[k] == "R" and k + 1 < len(tiles) and tiles[k + 1] == "S"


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


class ContextModel:
    """The outcome table of one context: a two-tile track (one tile before the finish) standing in for every tile
    of that context, and every option's outcome from each entry state seen so far."""

    COLUMNS = ("code", "cell", "steps", "next_key", "next_offset")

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
        self.outcomes = Rows()
        self._onward = Rows()  # (G, G) true costs of every option from each outcome, filled on demand
        self.online = 0  # entry states simulated on demand (not in the stored table)

    def simulate(self, local: torch.Tensor) -> dict[str, torch.Tensor]:
        """Run every option from option-frame states ``(n, 4)`` in tile 0: the columns ``code, cell, steps (n, G)``,
        ``next_key (n, G)`` and ``next_offset (n, G, 2)`` (see the module docstring)."""
        n, g = local.shape[0], self.n_goals
        out, _, _ = self.simulate_pairs(local.repeat_interleave(g, 0), torch.arange(g).repeat(n))
        return {name: value.view(n, g, *value.shape[1:]) for name, value in out.items()}

    def simulate_pairs(self, local: torch.Tensor, goal: torch.Tensor, record: bool = False):
        """Run option ``goal[i]`` from option-frame state ``local[i] (P, 4)`` in tile 0: the columns of each pair
        ``(P,)`` (``next_offset (P, 2)``), the end states (world frame of the context's track) and, with ``record``,
        ``(P, 3)``: whether the run crossed the exit edge onto a point outside a next straight, left turn or right
        turn (finally, or in the look-ahead of a stopped car; ``build_tables``)."""
        cfg = self.settings
        p = local.shape[0]
        start = self.frames.to_world(local, torch.zeros(p, dtype=torch.long))
        # An option is expected to take V_g(s) steps (its true cost); on the track it can take longer only when it
        # lands past its exit outside the next tile and crashes there, again and again. Cut it off after
        # ``stuck_slack`` steps more than expected (and never later than the step limit). Options expected to take the
        # step limit or more, and those more than ``prune_margin`` steps slower here than the fastest, are not run:
        # they are stored as skipped from this state.
        costs = self.executor.true_costs(start, torch.zeros(p, dtype=torch.long))
        expected = costs.gather(1, goal[:, None])[:, 0]
        limit = (expected.ceil() + cfg.stuck_slack).clamp(max=cfg.option_step_limit)
        hopeless = expected >= cfg.option_step_limit
        if cfg.prune_margin is not None:
            hopeless |= expected > costs.amin(1) + cfg.prune_margin
        limit = torch.where(hopeless, 0, limit).long()
        tile = torch.zeros(p, dtype=torch.long)
        ran, illegal = _run_recording(self.executor, start, tile, goal, limit, self.context[0] == "L", record)
        cell = self.executor.exit_cell(ran.state, tile)
        code = torch.full((p,), GOING, dtype=torch.uint8)
        code[ran.finished] = FINISHED
        code[ran.failed] = FAILED
        code[hopeless] = SKIPPED
        out = {"code": code, "cell": cell.to(cell_dtype(self.n_goals)), "steps": ran.steps.to(torch.int32)}
        out["next_key"], out["next_offset"] = self.encode_next(code, ran.state)
        return out, ran.state, illegal

    def encode_next(self, code: torch.Tensor, end: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The next-tile columns of runs that went on, from their end states (world frame of the context's track)."""
        key = torch.zeros(len(code), dtype=torch.int32)
        offset = torch.zeros(len(code), 2, dtype=torch.float32)
        going = code == GOING
        if self.track.n_tiles > 1 and bool(going.any()):
            nxt = self.frames.to_local(end[going], torch.ones(int(going.sum()), dtype=torch.long))
            key[going], offset[going] = encode_state(nxt, self.next_set.grid)
        return key, offset

    def add(self, local: torch.Tensor, key: torch.Tensor, batch: int = _CARS_PER_BATCH) -> None:
        """Simulate and store the outcomes of states ``(n, 4)`` with distinct keys not yet in the table."""
        step = max(1, batch // self.n_goals)
        for i in range(0, len(key), step):  # a loop over batches of entry states, each batched over all options
            self.outcomes.append(key[i:i + step], self.simulate(local[i:i + step]))

    def lookup(self, local: torch.Tensor, key: torch.Tensor) -> dict[str, torch.Tensor]:
        """Outcomes from snapped option-frame states ``(n, 4)`` with keys ``(n,)``: ``finished, failed,
        skipped, cell, steps, next_key (n, G)`` (``next_key``: the next tile's grid node nearest the end state, long)
        and
        ``pos (n,)``, the rows of the entries (``next_states`` gives the end states themselves)."""
        pos, found = self.outcomes.find(key)
        if not bool(found.all()):
            new = (~found).nonzero().flatten()
            _, first = first_of_each(key[new])
            self.online += len(first)
            self.add(local[new[first]], key[new[first]])
            pos, found = self.outcomes.find(key)
        code = self.outcomes.get("code", pos)
        out = {"finished": code == FINISHED, "failed": code == FAILED, "skipped": code == SKIPPED,
               "cell": self.outcomes.get("cell", pos).long(), "steps": self.outcomes.get("steps", pos),
               "next_key": self.outcomes.get("next_key", pos).long(),
               "pos": pos}
        return out

    def next_states(self, pos: torch.Tensor) -> torch.Tensor:
        """``(n, G, 4)`` float64 end states of rows ``pos`` in the next tile's option frame."""
        key = self.outcomes.get("next_key", pos)
        offset = self.outcomes.get("next_offset", pos)
        return decode_state(key.reshape(-1), offset.reshape(-1, 2), self.next_set.grid).view(*key.shape, 4)

    def landings(self, out: dict[str, torch.Tensor]) -> torch.Tensor:
        """``(m,)`` where the ``m`` options of ``lookup``'s ``out`` that went on (``going_on``, in flat order) landed:
        ``cell * N + node``, their goal cell and the next tile's nearest grid node (of ``N``)."""
        going = going_on(out).reshape(-1)
        return out["cell"].reshape(-1)[going] * self.next_set.grid.n_nodes + out["next_key"].reshape(-1)[going]

    def best_onward(self, out: dict[str, torch.Tensor], following: torch.Tensor, landed=None) -> torch.Tensor:
        """``(n, G)``: the value of going on after each option from the entries of ``lookup``'s ``out``, for the next
        tile's completion values ``following (n_cells, G)``: ``V_g*(s') + following[c', g*]`` at its outcome's goal
        cell ``c'`` and end state ``s'``, where ``g*`` is the option that minimises ``V_g'(n') + following[c', g']`` at
        the grid node ``n'`` nearest ``s'`` (the state the next tile's model samples start from); ``inf`` where the
        option did not go on. The min over the options is taken once per landing (cell and node), and only ``g*`` is
        interpolated at ``s'``. ``landed``: the distinct ``landings`` and the index of each outcome's, when the caller
        has them already."""
        n, g = out["cell"].shape
        result = torch.full((n * g,), float("inf"))
        going = going_on(out).reshape(-1).nonzero().flatten()
        if len(going) and self.track.n_tiles > 1:
            nodes, opts = self.next_set.grid.n_nodes, self.next_set
            pair, inverse = landed if landed is not None else torch.unique(self.landings(out), return_inverse=True)
            costs = opts.true_costs_at_nodes(torch.remainder(pair, nodes))  # (U, G)
            best = (costs + following.index_select(0, torch.div(pair, nodes, rounding_mode="floor"))).argmin(1)
            option = best.index_select(0, inverse)  # (m,) g* of each outcome that went on
            offset = self.outcomes.get("next_offset", out["pos"]).reshape(-1, 2).index_select(0, going)
            corners = decode_corners(out["next_key"].reshape(-1).index_select(0, going), offset, opts.grid)
            cell = out["cell"].reshape(-1).index_select(0, going)
            value = opts.true_costs_of(corners, option) + following.view(-1).index_select(0, cell * g + option)
            result.index_copy_(0, going, value)  # distinct outcomes: a plain write
        return result.view(n, g)

    # -- files --------------------------------------------------------------------------------------------

    def save(self, path: Path, fingerprint: str, stats: dict) -> None:
        meta = {"context": self.context, "library": fingerprint,
                "settings": json.dumps(asdict(self.settings), sort_keys=True), "stats": json.dumps(stats)}
        tensors = self.outcomes.export()
        write(Path(path), STORE_KIND, tensors, meta, compress=list(tensors))

    @classmethod
    def load(cls, path: Path, context: str, library: OptionLibrary, fingerprint: str,
             settings: ModelSettings) -> tuple[ContextModel, dict]:
        """Load and validate a table; raises ``OptionModelError`` for a file this run must not use."""
        path = Path(path)
        expected = {"context": context, "library": fingerprint,
                    "settings": json.dumps(asdict(settings), sort_keys=True)}
        header = read_header(path, STORE_KIND)
        meta = header.metadata
        for key, want in expected.items():
            if meta.get(key) != want:
                what = "the option library it was built from" if key == "library" else key
                raise STORE_KIND.fail(path, f"does not match this run: {what} is {meta.get(key)!r} in the file but "
                                            f"{want!r} in the run")
        n = header.stored_as("keys")[1][0] if "keys" in header.tensors and len(header.stored_as("keys")[1]) == 1 else 0
        g = library.n_goals
        shapes = {"keys": ((n,), torch.long), "code": ((n, g), torch.uint8), "cell": ((n, g), cell_dtype(g)),
                  "steps": ((n, g), torch.int32),
                  "next_key": ((n, g), torch.int32), "next_offset": ((n, g, 2), torch.float32)}
        tensors = read_tensors(header, STORE_KIND, shapes, finite=("next_offset",))
        if bool((tensors["code"] > SKIPPED).any()):
            raise STORE_KIND.fail(path, "is corrupted: tensor code holds an unknown outcome code")
        model = cls(context, library, settings)
        model.outcomes.append(tensors["keys"], {c: tensors[c] for c in cls.COLUMNS})
        try:
            stats = json.loads(meta.get("stats", "{}"))
        except json.JSONDecodeError:
            stats = {}
        return model, stats if isinstance(stats, dict) else {}


NEXT_KINDS = ("S", "L", "R")


def _outside_next(end: torch.Tensor, turn: bool) -> torch.Tensor:
    """``(N, 3)``: for cars that crossed tile 0's exit edge onto ``end`` (world frame of a context's track, which is
    tile 0's option frame), whether that point lies outside a next straight, left turn or right turn, as
    ``sim.track_step`` decides it (the margin of the next tile at the point, in its mirrored frame for a right
    turn)."""
    ex, ey = exit_frame(end[:, 0], end[:, 1], turn)
    return torch.stack([~(tile_margin(ex, ey, False) > 0), ~(tile_margin(ex, ey, True) > 0),
                        ~(tile_margin(ex, -ey, True) > 0)], 1)


def _run_recording(executor: OptionExecutor, state: torch.Tensor, tile: torch.Tensor, goal: torch.Tensor,
                   limit: torch.Tensor, turn: bool, record: bool):
    """``executor.run_options`` on a one- or two-tile context track, and, with ``record``, ``(N, 3)``: whether the run
    ever crossed the exit edge onto a point outside a next straight, left or right turn, either finally or in the
    look-ahead a stopped car makes before speeding up straight on (``sim.TrackSim.crash_ahead``). On a finish context
    (one tile) every crossing finishes; a run with no such crossing drives the same on every context of its tile."""
    if not record:
        return run_options(executor, state, tile, goal, limit), None
    illegal = torch.zeros(state.shape[0], 3, dtype=torch.bool)
    sim = executor.sim

    def look_ahead(idx: torch.Tensor, s: torch.Tensor, k: torch.Tensor) -> None:
        stopped = (s[:, 3] < SPEED_STEP / 2).nonzero().flatten()
        if len(stopped):  # the look-ahead of stopped cars: does speeding up straight on cross the exit edge?
            probe = sim.step(s.index_select(0, stopped), k.index_select(0, stopped),
                             torch.full((len(stopped),), STRAIGHT_ON, dtype=torch.long))
            crossed = probe.finished.nonzero().flatten()
            if len(crossed):  # distinct cars: a plain or-in
                illegal[idx[stopped[crossed]]] |= _outside_next(probe.state[crossed], turn)

    run = run_options(executor, state, tile, goal, limit, before_step=look_ahead)
    crossed = run.finished.nonzero().flatten()
    if len(crossed):
        illegal[crossed] |= _outside_next(run.state[crossed], turn)
    return run, illegal


def build_tables(library: OptionLibrary, settings: ModelSettings, contexts, local: torch.Tensor | None = None,
                 key: torch.Tensor | None = None, workers: int = 1) -> dict[str, tuple[ContextModel, dict]]:
    """Build the outcome tables of ``contexts`` over their entry bands (or the given snapped states and keys).

    The contexts of one tile type share one run of every option from every entry: the run on the type's finish
    context (``SF``, ``LF``), where every crossing of the exit edge ends the option. On the context ``XN`` (next
    tile ``N``) a run goes exactly the same way unless it crosses onto a point outside tile ``N``, finally or in a
    stopped car's look-ahead (``_run_recording``): those runs alone are simulated again on ``XN``'s own track. The
    other runs went on into tile ``N`` where the finish run finished: their end states give ``N``'s entry states.
    A single context of a type is simulated directly. ``workers`` > 1 builds the two tile types side by side.

    Returns ``{context: (table, stats)}``; the stats hold each table's CPU (its thread's) and wall seconds (the
    shared run counted with the finish context) and the runs simulated again.
    """
    def build_kind(kind: str) -> dict[str, tuple[ContextModel, dict]]:
        return _build_kind(library, settings, [c for c in contexts if c[0] == kind], local, key)

    with single_threaded_ops():
        parts = map_workers(build_kind, [k for k in ("S", "L") if any(c[0] == k for c in contexts)], workers)
    return {context: built for part in parts for context, built in part.items()}


def _build_kind(library: OptionLibrary, settings: ModelSettings, wanted: list[str], local, key) -> dict:
    kind = wanted[0][0]
    out = {}
    base = ContextModel(kind + "F", library, settings)
    band_local, band_key = entry_band(base.grid, settings.snap_cells) if local is None else (local, key)
    n, g = len(band_key), library.n_goals
    if len(wanted) == 1:
        cpu0, wall0 = time.thread_time(), time.perf_counter()
        model = ContextModel(wanted[0], library, settings)
        model.add(band_local, band_key)
        return {wanted[0]: (model, {"cpu_s": time.thread_time() - cpu0, "wall_s": time.perf_counter() - wall0,
                                    "entries": n})}
    cpu0, wall0 = time.thread_time(), time.perf_counter()
    step = max(1, _CARS_PER_BATCH // g)
    columns, ends, illegal = [], [], []
    for i in range(0, n, step):  # a loop over batches of entry states, each batched over all options
        m = len(band_key[i:i + step])
        cols, end, ill = base.simulate_pairs(band_local[i:i + step].repeat_interleave(g, 0),
                                             torch.arange(g).repeat(m), record=True)
        columns.append(cols)
        ends.append(end)
        illegal.append(ill)
    columns = {name: torch.cat([c[name] for c in columns]) for name in base.COLUMNS}
    end, illegal = torch.cat(ends), torch.cat(illegal)
    shared = {"cpu_s": time.thread_time() - cpu0, "wall_s": time.perf_counter() - wall0}
    for context in wanted:
        cpu0, wall0 = time.thread_time(), time.perf_counter()
        model = base if context == kind + "F" else ContextModel(context, library, settings)
        cols = {name: value.clone() for name, value in columns.items()}
        again = 0
        if context[1] != "F":
            cols["code"][cols["code"] == FINISHED] = GOING  # crossed onto tile N: went on
            cols["next_key"], cols["next_offset"] = model.encode_next(cols["code"], end)
            redo = illegal[:, NEXT_KINDS.index(context[1])].nonzero().flatten()
            again = len(redo)
            for i in range(0, len(redo), _CARS_PER_BATCH):
                part = redo[i:i + _CARS_PER_BATCH]
                fresh, _, _ = model.simulate_pairs(band_local[torch.div(part, g, rounding_mode="floor")], part % g)
                for name, value in fresh.items():
                    cols[name][part] = value
        model.outcomes.append(band_key, {name: v.view(n, g, *v.shape[1:]) for name, v in cols.items()})
        stats = {"cpu_s": time.thread_time() - cpu0, "wall_s": time.perf_counter() - wall0, "entries": n,
                 "simulated_again": again, "shared_run": kind + "F"}
        out[context] = (model, stats)
    first = out[kind + "F"][1] if kind + "F" in out else out[wanted[0]][1]  # the shared run counts with one
    first["cpu_s"] += shared["cpu_s"]
    first["wall_s"] += shared["wall_s"]
    return out


def going_on(out: dict[str, torch.Tensor]) -> torch.Tensor:
    """Options that went on into the next tile: neither finished, failed nor skipped."""
    return ~out["finished"] & ~out["failed"] & ~out["skipped"]


def model_dir(library_path: Path, library: OptionLibrary, settings: ModelSettings) -> Path:
    """Where a library's option model lives: beside the library file, named by the library's fingerprint, the
    settings, the table format and the dynamics version (a re-learned library, other settings, a new format or a
    changed simulator get a directory of their own)."""
    library_path = Path(library_path)
    key = f"{FORMAT_VERSION}:{ta_torch.sim.DYNAMICS_VERSION}:{library_fingerprint(library)}:{settings.digest()}"
    digest = hashlib.sha256(key.encode()).hexdigest()[:12]
    return library_path.parent / f"{library_path.stem}.model-{digest}"


def obtain_model(directory: Path | None, library: OptionLibrary, settings: ModelSettings, contexts,
                 log=lambda msg: None, workers: int = 1) -> tuple[dict[str, ContextModel], dict]:
    """Load the tables of ``contexts`` from ``directory``, building (and saving) the missing ones; with ``directory``
    None, build them all in memory and save nothing.

    Returns the tables and a summary: which contexts were built and loaded, the CPU and wall seconds the tables
    took to build (recorded in each file, so a loaded table still reports its cost), and their bytes on disk.
    """
    directory = None if directory is None else Path(directory)
    fingerprint = None if directory is None else library_fingerprint(library)  # in memory: no file to key
    models, built, loaded = {}, [], []
    cpu, wall, size = 0.0, 0.0, 0
    missing = [c for c in contexts if directory is None or not (directory / f"{c}.safetensors").exists()]
    fresh = build_tables(library, settings, missing, workers=workers) if missing else {}
    for context in contexts:
        if context in fresh:
            models[context], stats = fresh[context]
            built.append(context)
            if directory is not None:
                path = directory / f"{context}.safetensors"
                models[context].save(path, fingerprint, stats)
                size += path.stat().st_size
                log(f"option model {context}: {stats['entries']} entry states x {library.n_goals} options in "
                    f"{stats['cpu_s']:.1f} s CPU, saved to {path}")
        else:
            path = directory / f"{context}.safetensors"
            models[context], stats = ContextModel.load(path, context, library, fingerprint, settings)
            loaded.append(context)
            size += path.stat().st_size
        cpu += float(stats.get("cpu_s", 0.0))
        wall += float(stats.get("wall_s", 0.0))
    return models, {"dir": None if directory is None else str(directory), "built": built, "loaded": loaded,
                    "cpu_s": cpu, "wall_s": wall, "bytes": size}


__all__ = [
    "CONTEXTS",
    "ContextModel",
    "ModelSettings",
    "OptionModelError",
    "build_tables",
    "going_on",
    "model_dir",
    "next_mirrored",
    "obtain_model",
    "tile_context",
    "track_contexts",
]
