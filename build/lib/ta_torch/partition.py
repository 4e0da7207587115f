"""Goal sets: the uniform partition of a region's termination set into ``n_u x n_h x n_v`` cells (SPEC 3).

A terminating state is described in the entry frame of the next tile (the exit frame of the tile left):
lateral offset ``u`` in ``[-0.5, 0.5]`` (clamped), relative heading ``h`` in ``(-90, 90)`` degrees and
velocity ``v`` in ``(0, 0.4]``. Cells are numbered ``(bu * n_h + bh) * n_v + bv``.

Cells are always computed in the option frame of the tile being left; for a right turn that frame is
mirrored, which is the SPEC's mirroring of the ``u`` and ``h`` blocks. (With an even ``n_h`` a block
boundary falls on ``h = 0``, a lattice heading; computing in the option frame keeps that case exact.)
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
    """``n_u x n_h x n_v`` goal cells over the termination set."""

    n_u: int
    n_h: int
    n_v: int

    def __post_init__(self):
        for key in ("n_u", "n_h", "n_v"):
            check_positive_int(f"partition.{key}", getattr(self, key), PartitionError)
        n_speeds = round(MAX_SPEED / SPEED_STEP)
        if self.n_v > n_speeds:
            raise PartitionError(
                f"partition.n_v={self.n_v} exceeds the {n_speeds} velocities a terminating car can have; use 1..{n_speeds}"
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
