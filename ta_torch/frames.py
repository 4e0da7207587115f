"""Tile frames and the homomorphism ``f`` from a track tile into its tile type's option frame (SPEC section 4).

A straight and a left turn map by translation and rotation; a right turn is a mirrored left turn:
``y -> -y``, ``heading -> -heading``, actions recoded by ``i -> 2 - i`` (the sign of ``d_heading``), and the
goal cells' ``u`` and ``h`` blocks mirrored (cells are computed in the mirrored option frame, see ``partition``).
"""

from __future__ import annotations

import torch

from ta_torch.sim import HEADING_STEP, heading_index, wrap_index
from ta_torch.track import Track


def recode_action(action: torch.Tensor, mirror: torch.Tensor) -> torch.Tensor:
    """Option-frame action <-> track action: ``a = 3 i + j`` becomes ``3 (2 - i) + j`` where ``mirror < 0``.

    The map is its own inverse. Shapes: ``(N,)`` long actions, ``(N,)`` float mirror signs.
    """
    i = torch.div(action, 3, rounding_mode="floor")
    return torch.where(mirror < 0, action + 3 * (2 - 2 * i), action)


class TrackFrames:
    """The homomorphisms of every tile of a track, batched over cars.

    Attributes:
        table: ``Track.tile_table()``, per-tile rows of ``K + 1`` entries.
        heading_index: ``(K + 1,)`` entry heading of each tile in lattice units (row K: the finish pose).
    """

    def __init__(self, track: Track):
        self.track = track
        self.table = track.tile_table()
        finish_index = round(track.finish.heading / HEADING_STEP)
        self.heading_index = torch.cat([track.heading_index(), torch.tensor([finish_index])]).to(torch.float64)
        t = self.table  # the pose of every tile in one matrix: one gather a batch (``_pose``)
        self.poses = torch.stack([t.ox, t.oy, t.cos, t.sin, t.mirror, self.heading_index], dim=1)

    def mirror(self, tile: torch.Tensor) -> torch.Tensor:
        return self.table.mirror.index_select(0, tile)

    def is_turn(self, tile: torch.Tensor) -> torch.Tensor:
        return self.table.is_turn.index_select(0, tile) > 0.5

    def _pose(self, tile: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """``(ox, oy, cos, sin, mirror, entry heading index)`` of each car's tile, each ``(N,)``: one ``index_select``
        of rows (not advanced indexing: eager CPU advanced indexing is some 30x slower here)."""
        return self.poses.index_select(0, tile).unbind(1)

    def to_local(self, state: torch.Tensor, tile: torch.Tensor) -> torch.Tensor:
        """World states ``(N, 4)`` of cars in tiles ``(N,)`` -> option-frame states ``(N, 4)``."""
        ox, oy, c, s, m, h0 = self._pose(tile)
        dx, dy = state[:, 0] - ox, state[:, 1] - oy
        rel = wrap_index(m * (torch.round(state[:, 2] / HEADING_STEP) - h0))  # one wrap: exact on integers
        return torch.stack([c * dx + s * dy, m * (c * dy - s * dx), rel * HEADING_STEP, state[:, 3]], dim=1)

    def to_world(self, local: torch.Tensor, tile: torch.Tensor) -> torch.Tensor:
        """Option-frame states ``(N, 4)`` of cars in tiles ``(N,)`` -> world states ``(N, 4)``."""
        ox, oy, c, s, m, h0 = self._pose(tile)
        lx, ly = local[:, 0], m * local[:, 1]
        h = wrap_index(h0 + m * heading_index(local[:, 2]))
        return torch.stack([ox + c * lx - s * ly, oy + s * lx + c * ly, h * HEADING_STEP, local[:, 3]], dim=1)
