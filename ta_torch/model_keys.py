"""The keys of option-model entry states: snapping option-frame states to grid nodes, the entry band of a tile,
the compact end states (a node and a float32 offset) and the growable tables of rows keyed by node.

A state's *key* is the flat index of its nearest grid node (``snap``). An end state is stored as that node and the
offset of the position from it (``encode_state``, float32 metres rounded toward zero, so the node stays the
nearest); ``decode_state`` and ``decode_corners`` read it back.
"""

from __future__ import annotations

import math

import torch

from ta_torch.grid import Corners, UniformGrid
from ta_torch.sim import HEADING_STEP, SPEED_STEP, wrap_index
from ta_torch.track import START_X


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


def entry_band(grid: UniformGrid, cells: int = 1, corners: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
    """Every snapped state a car can enter a tile with, every grid corner of such a state (``corners``), and the
    start state with its corners: ``(n, 4)`` states, ``(n,)`` keys.

    A car that crossed the previous exit edge this step, with heading ``h`` and speed ``v`` after the step,
    is at most ``v cos h`` past it: its nearest node lies at most half a cell beyond that, and the corners it is
    interpolated from (``grid.locate``, in x and y) at most one cell beyond.
    """
    nodes = grid.node_coords()
    x, y, h, v = nodes.unbind(1)
    reach = v * torch.cos(h) + cells * grid.spacing[0] * (1.0 if corners else 0.5) + 1e-9
    band = (x <= reach) & (y.abs() <= 0.5 + 1e-9) & (h.abs() <= math.pi / 2 + 1e-9) & (v > grid.spacing[3] / 2)
    start = torch.tensor([[START_X, 0.0, 0.0, 0.0]], dtype=nodes.dtype)
    start_corners = nodes.index_select(0, grid.locate(start).index.reshape(-1))  # the start state's own corners
    local, key = snap(torch.cat([nodes[band], start, start_corners]), grid, cells)
    key, first = first_of_each(key)
    return local[first], key


def mirror_nodes(grid: UniformGrid) -> torch.Tensor:
    """``(M,)`` long: the node of every grid node's mirror image across the lane's centre line, ``(x, -y, -h, v)``, on
    a tile grid symmetric about ``y = 0`` and ``h = 0`` (``low`` -0.5 m and -pi, ``dy`` dividing 0.5 m)."""
    n = torch.arange(grid.n_nodes)
    sizes = grid.size
    v = n % sizes[3]
    h = torch.div(n, sizes[3], rounding_mode="floor") % sizes[2]
    iy = torch.div(n, sizes[3] * sizes[2], rounding_mode="floor") % sizes[1]
    ix = torch.div(n, sizes[3] * sizes[2] * sizes[1], rounding_mode="floor")
    return ((ix * sizes[1] + (sizes[1] - 1 - iy)) * sizes[2] + (sizes[2] - h) % sizes[2]) * sizes[3] + v


class Rows:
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


def cell_dtype(n_cells: int) -> torch.dtype:
    return torch.uint8 if n_cells <= 255 else torch.int16 if n_cells <= 32767 else torch.int32


def encode_state(local: torch.Tensor, grid: UniformGrid) -> tuple[torch.Tensor, torch.Tensor]:
    """Option-frame states ``(n, 4)`` -> their nearest grid node ``(n,)`` int32 and the offset of their position from
    it, ``(n, 2)`` float32 rounded toward zero (so that the node stays the nearest; see ``decode_state``)."""
    snapped, key = snap(local, grid)
    offset64 = local[:, :2] - snapped[:, :2]
    offset = offset64.float()
    away = offset.double().abs() > offset64.abs()
    offset = torch.where(away, torch.nextafter(offset, torch.zeros_like(offset)), offset)
    return key.to(torch.int32), offset


def decode_state(key: torch.Tensor, offset: torch.Tensor, grid: UniformGrid) -> torch.Tensor:
    """``(n, 4)`` float64 states from ``encode_state``: node position plus offset, and the node's heading and speed as
    the simulator writes them (``h * HEADING_STEP`` for lattice index ``h``, ``v / 10`` for speed index ``v``)."""
    key = key.long()
    sizes = grid.size
    v = key % sizes[3]
    h = torch.div(key, sizes[3], rounding_mode="floor") % sizes[2]
    iy = torch.div(key, sizes[3] * sizes[2], rounding_mode="floor") % sizes[1]
    ix = torch.div(key, sizes[3] * sizes[2] * sizes[1], rounding_mode="floor")
    x = grid.low[0] + ix.double() * grid.spacing[0] + offset[:, 0].double()
    y = grid.low[1] + iy.double() * grid.spacing[1] + offset[:, 1].double()
    heading = wrap_index(torch.round((grid.low[2] + h.double() * grid.spacing[2]) / HEADING_STEP)) * HEADING_STEP
    lattice = torch.round((grid.low[3] + v.double() * grid.spacing[3]) / SPEED_STEP)
    speed = lattice / 10.0 if SPEED_STEP == 0.1 else lattice * SPEED_STEP
    return torch.stack([x, y, heading, speed], 1)


def decode_corners(key: torch.Tensor, offset: torch.Tensor, grid: UniformGrid) -> Corners:
    """``grid.locate(decode_state(key, offset, grid))`` for a grid that interpolates x and y and looks heading and speed
    up (``exact``), straight from the node and the offset (the same corners; weights up to float rounding)."""
    if tuple(grid.exact) != (False, False, True, True):
        return grid.locate(decode_state(key, offset, grid))
    key = key.long()
    plane = grid.size[2] * grid.size[3]  # x and y strides: nodes per (x, y) position, per x row
    iy = torch.div(key, plane, rounding_mode="floor") % grid.size[1]
    ix = torch.div(key, plane * grid.size[1], rounding_mode="floor")
    base = key - (ix * grid.size[1] + iy) * plane  # the heading and speed part of the flat index
    lows, fracs = [], []
    for d, i in ((0, ix), (1, iy)):  # as grid.locate: clamped to the grid, the top cell's upper node for the last
        t = (i.double() + offset[:, d].double() / grid.spacing[d]).clamp(0, grid.size[d] - 1)
        i0 = torch.floor(t).clamp(max=max(grid.size[d] - 2, 0))
        lows.append(i0.long())
        fracs.append(t - i0)
    x1 = (lows[0] + 1).clamp(max=grid.size[0] - 1)
    y1 = (lows[1] + 1).clamp(max=grid.size[1] - 1)
    stride = grid.size[1] * plane
    index = torch.stack([base + lows[0] * stride + lows[1] * plane, base + lows[0] * stride + y1 * plane,
                         base + x1 * stride + lows[1] * plane, base + x1 * stride + y1 * plane], 1)
    fx, fy = fracs
    weight = torch.stack([(1 - fx) * (1 - fy), (1 - fx) * fy, fx * (1 - fy), fx * fy], 1)
    return Corners(index, weight)


def first_of_each(key: torch.Tensor, inverse: bool = False):
    """Distinct keys and the index of the first occurrence of each (and, with ``inverse``, the index of each key's
    distinct key)."""
    unique, where = torch.unique(key, return_inverse=True)
    first = torch.full((len(unique),), len(key), dtype=torch.long).scatter_reduce_(
        0, where, torch.arange(len(key)), reduce="amin")  # the least index of repeated keys
    return (unique, first, where) if inverse else (unique, first)
