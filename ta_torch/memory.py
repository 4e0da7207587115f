"""Memory estimates made before allocating Q-grids or option libraries, so a run stops with a message
instead of being killed."""

from __future__ import annotations

from pathlib import Path

from ta_torch.domain import GridSpacing
from ta_torch.partition import Partition
from ta_torch.sim import N_ACTIONS
from ta_torch.track import Track

FLOAT = 4
# A sparse transition row holds 4 corners of (int64 index + float32 weight), and building it simulates
# the 9 successors of a chunk in float64: a generous per-row working set.
ROW_BYTES = 4 * (8 + 4) + 8 * 40


class MemoryBudgetError(MemoryError):
    pass


def available_bytes() -> int | None:
    """``MemAvailable`` from /proc/meminfo, or None where it cannot be read."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except OSError:
        return None
    return None


def flat_bytes(track: Track, spacing: GridSpacing, chunk_nodes: int = 16384) -> int:
    nodes = sum(spacing.tile_grid(t != "S").n_nodes for t in track.tiles)
    return nodes * (N_ACTIONS + 2) * FLOAT + chunk_nodes * N_ACTIONS * ROW_BYTES * 4


def library_bytes(spacing: GridSpacing, partition: Partition, chunk_nodes: int = 16384) -> int:
    g = partition.n_cells
    total = 0
    for turn in (False, True):
        m = spacing.tile_grid(turn).n_nodes
        total += g * m * (N_ACTIONS + 1) * FLOAT  # q and v_true, kept for both kinds
    m = spacing.tile_grid(True).n_nodes  # working set while learning the larger (turn) set
    total += m * 2 * g * FLOAT + chunk_nodes * N_ACTIONS * (2 * g * FLOAT * 2 + ROW_BYTES) * 4
    return total


def check_memory(track: Track | None, spacing: GridSpacing, partition: Partition | None,
                 available: int | None = None) -> dict:
    """Raise ``MemoryBudgetError`` when the stages switched on would not fit in available memory."""
    available = available_bytes() if available is None else available
    need = {}
    if track is not None:
        need["flat"] = flat_bytes(track, spacing)
    if partition is not None:
        need["library"] = library_bytes(spacing, partition)
    if available is None:
        return need
    for stage, bytes_ in need.items():
        if bytes_ > available:
            fix = ("a coarser grid (grid.dx, grid.dy) or a shorter track" if stage == "flat"
                   else "fewer goal sets (partition.n_u, n_h, n_v) or a coarser grid (grid.dx, grid.dy)")
            raise MemoryBudgetError(
                f"the {stage} stage needs about {bytes_ / 2**30:.1f} GiB but only {available / 2**30:.1f} GiB is "
                f"available; use {fix}, or switch the stage off (stages.{'flat' if stage == 'flat' else 'hrl'}=false)"
            )
    return need
