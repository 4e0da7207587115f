"""Goal sets: the uniform partition of a region's termination set into ``n_u x n_h x n_v`` cells (SPEC 3).

A terminating state is described in the entry frame of the next tile (the exit frame of the tile left):
lateral offset ``u`` in ``[-0.5, 0.5]`` (clamped), relative heading ``h`` in ``(-90, 90)`` degrees and
velocity ``v`` in ``(0, 0.4]``. Cells are numbered ``(bu * n_h + bh) * n_v + bv``.

Cells are always computed in the option frame of the tile being left; for a right turn that frame is
mirrored, which is the SPEC's mirroring of the ``u`` and ``h`` blocks. (With an even ``n_h`` a block
boundary falls on ``h = 0``, a lattice heading; computing in the option frame keeps that case exact.)

``Airports`` is the same goal grid learned as an airports hierarchy (Moore and Baird 1999): the options of a coarser
grid drive far from the exit, each fine option only the last ``band`` metres (``option_learning.learn_library``).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ta_torch.errors import UserError, check_positive_int
from ta_torch.sim import HEADING_STEP, MAX_SPEED, SPEED_STEP


class PartitionError(UserError, ValueError):
    """A partition or pseudo-reward setting that cannot run; the message names the key."""


@dataclass(frozen=True)
class Partition:
    """``n_u x n_h x n_v`` goal cells over the termination set (default: the paper's 5 x 5 x 4 = 100)."""

    n_u: int = 5
    n_h: int = 5
    n_v: int = 4

    def __post_init__(self):
        for key in ("n_u", "n_h", "n_v"):
            check_positive_int(f"partition.{key}", getattr(self, key), PartitionError)
        n_speeds = round(MAX_SPEED / SPEED_STEP)
        if self.n_v > n_speeds:
            raise PartitionError(
                f"partition.n_v={self.n_v} exceeds the {n_speeds} velocities a terminating car can have; "
                f"use 1..{n_speeds}"
            )

    @property
    def n_cells(self) -> int:
        return self.n_u * self.n_h * self.n_v

    @property
    def name(self) -> str:
        return f"{self.n_u}x{self.n_h}x{self.n_v}"

    def cell(self, ey: torch.Tensor, h_rel: torch.Tensor, speed: torch.Tensor) -> torch.Tensor:
        """Goal cell of terminating states, ``(N,)`` long.

        Args:
            ey: ``(N,)`` lateral offset in the exit frame (m).
            h_rel: ``(N,)`` heading relative to the exit heading (rad), on the 10 degree lattice.
            speed: ``(N,)`` velocity (m per step).
        """
        u = ey.clamp(-0.5, 0.5)
        bu = torch.floor((u + 0.5) * self.n_u).clamp(0, self.n_u - 1)
        # integer arithmetic on lattice indices keeps block boundaries exact
        h_steps = torch.round(h_rel / HEADING_STEP) + 9  # 1..17 for (-90, 90) deg
        bh = torch.floor(h_steps * self.n_h / 18).clamp(0, self.n_h - 1)
        v_steps = torch.round(speed / SPEED_STEP)  # 1..4
        n_speeds = round(MAX_SPEED / SPEED_STEP)
        bv = (torch.ceil(v_steps * self.n_v / n_speeds) - 1).clamp(0, self.n_v - 1)
        return ((bu * self.n_h + bh) * self.n_v + bv).long()

    def blocks(self, cell: torch.Tensor) -> torch.Tensor:
        """Cells ``(...)`` -> block indices ``(..., 3)`` as ``(bu, bh, bv)``."""
        bv = cell % self.n_v
        bh = torch.div(cell, self.n_v, rounding_mode="floor") % self.n_h
        bu = torch.div(cell, self.n_v * self.n_h, rounding_mode="floor")
        return torch.stack([bu, bh, bv], dim=-1)

    def block_distance(self) -> torch.Tensor:
        """``(n_cells, n_cells)`` L1 distance between cells in blocks."""
        b = self.blocks(torch.arange(self.n_cells))
        return (b[:, None, :] - b[None, :, :]).abs().sum(-1).to(torch.float32)

    def exit_states(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """A fine sample of the termination set: ``(u, h, v)`` over 100 offsets and every lattice heading and speed
        a terminating car can have (for comparing the cells of two partitions)."""
        n_speeds = round(MAX_SPEED / SPEED_STEP)
        u = (torch.arange(100, dtype=torch.float64) + 0.5) / 100 - 0.5
        h = torch.arange(-8, 9, dtype=torch.float64) * HEADING_STEP
        v = torch.arange(1, n_speeds + 1, dtype=torch.float64) * SPEED_STEP
        uu, hh, vv = torch.meshgrid(u, h, v, indexing="ij")
        return uu.reshape(-1), hh.reshape(-1), vv.reshape(-1)


@dataclass(frozen=True)
class Airports(Partition):
    """The ``n_u x n_h x n_v`` goal grid as an airports hierarchy (Moore and Baird 1999).

    Far from the exit, every fine option drives like the coarse option (a goal set of the ``coarse_n_u x coarse_n_h x
    coarse_n_v`` grid) that holds most of its goal set; within ``band`` metres of the exit edge (measured along the
    tile: x for a straight, the arc at the turn's middle radius for a turn) it drives by its own values, learned
    only there. The abstract MDP sees the fine options, with their true costs.
    """

    coarse_n_u: int = 3
    coarse_n_h: int = 3
    coarse_n_v: int = 2
    band: float = 0.5

    def __post_init__(self):
        super().__post_init__()
        coarse = self.coarse()  # checks the coarse counts (their keys named as partition.coarse_*)
        if coarse.n_cells >= self.n_cells:
            raise PartitionError(f"partition.coarse_n_u x coarse_n_h x coarse_n_v = {coarse.name} must have fewer goal "
                                 f"sets than the fine grid {Partition.name.fget(self)}")
        if not isinstance(self.band, (int, float)) or isinstance(self.band, bool) or not 0 < self.band < 10:
            raise PartitionError(f"partition.band must be a distance in metres in (0, 10); got {self.band!r}")

    def coarse(self) -> Partition:
        try:
            return Partition(self.coarse_n_u, self.coarse_n_h, self.coarse_n_v)
        except PartitionError as err:
            raise PartitionError(str(err).replace("partition.n_", "partition.coarse_n_")) from None

    @property
    def name(self) -> str:
        return f"{self.n_u}x{self.n_h}x{self.n_v}-airports-{self.coarse().name}-{self.band:g}m"

    def parents(self) -> torch.Tensor:
        """``(n_cells,)``: the coarse goal set that holds most of each fine goal set's exit states (ties: the first)."""
        u, h, v = self.exit_states()
        fine, coarse = self.cell(u, h, v), self.coarse().cell(u, h, v)
        counts = torch.zeros(self.n_cells, self.coarse().n_cells).index_put_((fine, coarse), torch.ones(len(u)),
                                                                            accumulate=True)
        return counts.argmax(1)


@dataclass(frozen=True)
class PseudoReward:
    """The pseudo-cost (a positive cost = a negative reward) of ending option ``g`` in cell ``c != g``.

    ``mode="graded"``: ``base + per_block * L1 block distance(c, g)``; ``mode="constant"``: ``base``.
    """

    mode: str = "graded"
    base: float = 5.0
    per_block: float = 5.0

    def __post_init__(self):
        if self.mode not in ("graded", "constant"):
            raise PartitionError(f"pseudo_reward.mode must be 'graded' or 'constant'; got {self.mode!r}")
        if self.base < 0 or self.per_block < 0:
            raise PartitionError(
                f"pseudo_reward.base and per_block are costs added for a wrong cell and must be >= 0; "
                f"got base={self.base}, per_block={self.per_block}"
            )

    def matrix(self, partition: Partition) -> torch.Tensor:
        """``(n_cells, G)`` terminal cost of reaching cell c under option g (``G = n_cells``)."""
        d = partition.block_distance()
        cost = self.base + (self.per_block * d if self.mode == "graded" else 0.0)
        return torch.where(d > 0, cost, torch.zeros_like(d))
