"""Memory estimates made before allocating Q-grids, option libraries or batches of cars, so that a run stops
with a message instead of being killed.

Each stage's estimate is a sum of parts (value tables, the value-iteration working set, the cars of a batched
learner); when a stage does not fit, the message gives the estimate in GiB, names the largest part and the
config setting that shrinks it. The constants are generous upper bounds of the working sets, not exact counts.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

from ta_torch.domain import GridSpacing, live_nodes
from ta_torch.errors import UserError
from ta_torch.learners.value_iteration import EXPAND_NODES
from ta_torch.partition import Partition
from ta_torch.sim import N_ACTIONS
from ta_torch.track import Track

FLOAT = 4
CORNERS = 4  # x and y are interpolated, heading and velocity looked up (grid.UniformGrid.exact)
DEFAULT_CHUNK_NODES = 16384
# A sparse successor row holds 4 corners of (int64 index + float32 weight), and building it simulates the node's
# step in float64: a generous per-row working set (one row per node: learners.value_iteration).
ROW_BYTES = 4 * (8 + 4) + 8 * 40
# Per (entry, option) of an option-model table in memory: outcome code, goal cell, next node (int32), offset (2 x
# float32); and while a table is read, its compressed bytes beside it.
OUTCOME_BYTES = 1 + 1 + 4 + 8
SAMPLED_OUTCOME_BYTES = 4 * 8 + 8 + 3  # an outcome the DP reads: next state (float64), goal cell (long), three flags
# A car of a batched learner: float64 states (current, next, resampled, local frames), corners and weights of
# where it is and where it lands, masks and indices. Goal-independent.
CAR_BYTES = 1024
# Per node of the flat track, while value iteration turns its successor values into the Q-grid (``_Expander`` of
# learners.value_iteration, ``EXPAND_NODES`` nodes at a time): the (n, 9) int64 successor-row tables, up to six
# alive while they are formed (headings, speeds, their sums, the rows, the stall mask's choice, a temporary), and the
# gathered (n, 9) float32 action costs with their transposed copy.
EXPAND_BYTES = N_ACTIONS * (6 * 8 + 2 * FLOAT)
# Per node of the flat track beyond its Q-grid and node values: the successor values and the copy the Q-grid is
# formed from, the domain's per-node tables, the blocks' successor rows. What the flat stage adds to the process
# (``flat.peak_rss_mib - flat.rss_before_mib`` on random tracks of 24-100 tiles, tests/test_memory.py) is 150-154
# bytes a node in all, Q-grid and values included; this keeps a margin.
FLAT_NODE_BYTES = 128
# Per car and goal: Q-learning's interpolated (G, N, A) costs, next costs and their masked copies, and the
# (G, N, C, A) gathers behind each of them (also for the true-value tables).
CAR_GOAL_BYTES = N_ACTIONS * FLOAT * CORNERS * 4
# Per car and goal of the abstract stage: the (N, G) true costs and completions and their (G, N, C) gathers.
ABSTRACT_CAR_GOAL_BYTES = FLOAT * CORNERS * 4


class MemoryBudgetError(UserError, MemoryError):
    """A stage that would not fit in memory; the message gives the estimate and the setting to change."""


class Part(NamedTuple):
    """One part of a stage's memory estimate.

    Attributes:
        what: what the bytes hold, for the message.
        bytes: the estimate.
        fix: the config setting(s) that shrink this part.
    """

    what: str
    bytes: int
    fix: str


GRID_FIX = "a coarser grid (grid.dx, grid.dy)"


def available_bytes() -> int | None:
    """``MemAvailable`` from /proc/meminfo, or None where it cannot be read."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except OSError:
        return None
    return None


def _track_nodes(track: Track, spacing: GridSpacing) -> int:
    return sum(spacing.tile_grid(t != "S").n_nodes for t in track.tiles)


def vi_working_bytes(chunk_nodes: int, values_width: int, block_nodes: int) -> int:
    """Value iteration: the block's successor rows and its successor values, and one chunk's new values (the
    positions of a chunk are backed up a few at a time, in slabs that stay in the cache)."""
    goals = max(1, values_width // 2)
    return block_nodes * (ROW_BYTES + goals * FLOAT) + chunk_nodes * values_width * FLOAT * 3


def cars_bytes(n_cars: int, n_goals: int, per_goal: int = CAR_GOAL_BYTES) -> int:
    """Working set of ``n_cars`` cars of a batched learner with ``n_goals`` goals each."""
    return n_cars * (CAR_BYTES + n_goals * per_goal)


def flat_bytes(track: Track, spacing: GridSpacing, chunk_nodes: int = DEFAULT_CHUNK_NODES) -> int:
    """The flat baseline learned by value iteration (the default learner): Q-grid, values and per-node tables
    (``FLAT_NODE_BYTES``), the Q-grid's formation from the successor values (``EXPAND_BYTES`` a node of a chunk)
    and the chunks' working set."""
    nodes = _track_nodes(track, spacing)
    return nodes * ((N_ACTIONS + 2) * FLOAT + FLAT_NODE_BYTES) + min(nodes, EXPAND_NODES) * EXPAND_BYTES + \
        chunk_nodes * N_ACTIONS * ROW_BYTES * 4


def _track_fix() -> str:
    return f"{GRID_FIX} or a shorter track (track.n_tiles of track=random, or track.tiles)"


def _live(spacing: GridSpacing, turn: bool) -> int:
    """Live nodes of a tile type's grid (``domain.live_nodes``): all of a straight's, about 65% of a turn's box."""
    return len(live_nodes(spacing.tile_grid(turn), turn))


def stored_sets_bytes(spacing: GridSpacing, partition: Partition) -> int:
    """Both option sets in memory: successor values and true costs, ``G`` float32 each, at the live nodes."""
    g = partition.n_cells
    return sum(_live(spacing, turn) * g * 2 * FLOAT for turn in (False, True))


def library_bytes(spacing: GridSpacing, partition: Partition, chunk_nodes: int = DEFAULT_CHUNK_NODES) -> int:
    """The option library learned by value iteration (the default learner): both sets and the working set."""
    g = partition.n_cells
    m = spacing.tile_grid(True).n_nodes  # working set while learning the larger (turn) set
    return stored_sets_bytes(spacing, partition) + m * 2 * g * FLOAT + vi_working_bytes(chunk_nodes, 2 * g, m)


def _learner_parts(learner, n_goals: int, table_nodes: int, block_nodes: int, true_values: bool) -> list[Part]:
    """What a low-level learner needs beyond the value tables it returns."""
    parts = []
    n_cars = getattr(learner, "n_cars", None)
    if n_cars is not None:
        parts.append(Part(f"{n_cars} cars", cars_bytes(n_cars, n_goals), "fewer cars (low_level.n_cars)"))
        parts.append(Part("updated-entry mask", table_nodes * N_ACTIONS, GRID_FIX))  # one bool per (node, action)
        if true_values:
            parts.append(Part("true-value Q-grid", n_goals * table_nodes * N_ACTIONS * FLOAT, GRID_FIX))
    chunk = getattr(learner, "chunk_nodes", None)
    if chunk is not None:
        width = 2 * n_goals if true_values else n_goals
        parts.append(Part("node values", table_nodes * width * FLOAT, GRID_FIX))
        parts.append(Part(f"value-iteration chunks of {chunk} nodes", vi_working_bytes(chunk, width, block_nodes),
                          "smaller chunks (low_level.chunk_nodes)"))
    return parts


def flat_parts(track: Track, spacing: GridSpacing, learner=None) -> list[Part]:
    """The flat baseline's estimate; ``learner=None`` assumes value iteration with the default chunks."""
    nodes = _track_nodes(track, spacing)
    size = f"{track.n_tiles} tiles, {nodes:,} nodes"
    if learner is None:
        return [Part(f"flat Q-grid, values and working set ({size})", flat_bytes(track, spacing), _track_fix())]
    parts = [Part(f"flat Q-grid ({size})", nodes * N_ACTIONS * FLOAT, _track_fix())]
    if getattr(learner, "chunk_nodes", None) is not None:  # value iteration forms the Q-grid from successor values
        parts.append(Part("successor values and per-node tables", nodes * FLAT_NODE_BYTES, _track_fix()))
        parts.append(Part(f"forming the Q-grid, {EXPAND_NODES} nodes at a time",
                          min(nodes, EXPAND_NODES) * EXPAND_BYTES, _track_fix()))
    block = spacing.tile_grid(True).n_nodes if set(track.tiles) - {"S"} else spacing.tile_grid(False).n_nodes
    return parts + _learner_parts(learner, 1, nodes, block, true_values=False)


def library_parts(spacing: GridSpacing, partition: Partition, learner=None) -> list[Part]:
    """The option library's estimate; ``learner=None`` assumes value iteration with the default chunks."""
    fix = f"fewer goal sets (partition.n_u, n_h, n_v) or {GRID_FIX}"
    if learner is None:
        return [Part("option sets and working set", library_bytes(spacing, partition), fix)]
    g = partition.n_cells
    m = spacing.tile_grid(True).n_nodes  # the larger (turn) set is the peak
    stored = stored_sets_bytes(spacing, partition)
    if getattr(learner, "n_cars", None) is not None:  # learners without successor values keep 9 action costs a node
        stored = sum(g * _live(spacing, turn) * (N_ACTIONS + 1) * FLOAT for turn in (False, True)) + \
            g * m * N_ACTIONS * FLOAT  # and the (G, M, A) table the learner returns
    return [Part(f"option sets ({g} goals)", stored, fix)] + _learner_parts(learner, g, m, m, true_values=True)


def abstract_parts(spacing: GridSpacing, partition: Partition, abstract, track: Track | None = None) -> list[Part]:
    """The abstract stage's cars, or the DP's option model (the library it reads is counted in the library stage).

    The DP keeps, until its backward pass, every option's outcome from each entry it samples (the next tile's state as
    float64, the goal cell, the flags): their number is bounded by the samples the track's tiles keep
    (``samples_per_cell`` per goal cell) and by the 8 contexts' entry bands; ``track=None`` takes the bands' bound
    alone.
    """
    n_cars = getattr(abstract, "n_cars", None)
    if n_cars is not None:
        per_car = cars_bytes(n_cars, partition.n_cells, ABSTRACT_CAR_GOAL_BYTES)
        return [Part(f"{n_cars} cars", per_car, "fewer cars (abstract.n_cars)")]
    g = partition.n_cells
    grid = spacing.tile_grid(False)
    # a generous bound of an entry band: the straight grid's nodes within 0.4 m (plus snapping) of the edge
    band = grid.size[1] * grid.size[2] * grid.size[3] * round(0.4 / spacing.dx + 1) // 2
    entries = 8 * band
    samples = getattr(abstract, "samples_per_cell", None)
    if track is not None and samples is not None:
        entries = min(entries, track.n_tiles * samples * g)
    fix = "fewer goal sets (partition.n_u, n_h, n_v) or fewer samples (abstract.samples_per_cell)"
    parts = [Part("outcomes of the sampled model entries (G each)", entries * g * SAMPLED_OUTCOME_BYTES, fix)]
    if getattr(abstract, "precompute", False):
        # 8 context tables of (entry, option) outcomes over their whole entry bands, and one build batch
        parts += [Part("option model tables", 8 * band * g * OUTCOME_BYTES, GRID_FIX),
                  Part("option model build batch", cars_bytes(300_000 // g * g, 1, 0), GRID_FIX)]
    else:
        parts.append(Part("outcome tables of the entries reached", entries * g * OUTCOME_BYTES, fix))
    return parts


def check_memory(track: Track | None, spacing: GridSpacing, partition: Partition | None,
                 available: int | None = None, learner=None, abstract=None, hrl_track: Track | None = None) -> dict:
    """Raise ``MemoryBudgetError`` when a stage switched on would not fit in available memory.

    Args:
        track: the flat baseline's track, or None when that stage is off.
        spacing: the value-grid spacing.
        partition: the option library's partition, or None when the hierarchical stage is off.
        available: bytes available; None reads ``MemAvailable`` (and checks nothing where it cannot be read).
        learner: the low-level learner (its ``n_cars`` or ``chunk_nodes`` are counted); None assumes value
            iteration with the default chunks.
        abstract: the abstract learner (its ``n_cars``, or the DP's option model and sampled outcomes), or None.
        hrl_track: the track of the hierarchical stage (bounds the DP's model entries), or None.
    Returns:
        ``{stage: bytes}`` of the stages switched on.
    """
    available = available_bytes() if available is None else available
    stages: dict[str, list[Part]] = {}
    if track is not None:
        stages["flat"] = flat_parts(track, spacing, learner)
    if partition is not None:
        stages["library"] = library_parts(spacing, partition, learner)
        if abstract is not None:
            stages["abstract"] = abstract_parts(spacing, partition, abstract, hrl_track)
    need = {stage: sum(p.bytes for p in parts) for stage, parts in stages.items()}
    if available is None:
        return need
    for stage, parts in stages.items():
        if need[stage] > available:
            biggest = max(parts, key=lambda p: p.bytes)
            detail = ", ".join(f"{p.what} {p.bytes / 2**30:.1f} GiB" for p in parts)
            switch = "stages.flat=false" if stage == "flat" else "stages.hrl=false"
            raise MemoryBudgetError(
                f"the {stage} stage needs about {need[stage] / 2**30:.1f} GiB ({detail}) but only "
                f"{available / 2**30:.1f} GiB is available; use {biggest.fix}, or switch the stage off ({switch})"
            )
    return need
