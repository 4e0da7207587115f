"""Uniform grids: multilinear corners and weights, batched interpolation, and the reduction of TD errors.

A grid's nodes are laid out in C order (last dimension fastest) and addressed by one flat index, so that
a value table is one tensor ``(B, M, *F)``: ``B`` value functions (goals, options) over ``M = prod(size)``
nodes with trailing features ``F`` (actions). Interpolation follows ``torch.nn.functional.grid_sample`` with
``align_corners=True`` and ``padding_mode="border"`` (coordinates are clamped to the grid) for ordinary
dimensions; periodic dimensions wrap around (heading).

Glossary: ``t`` := fractional node coordinate ``(coord - low) / spacing``; ``i0, i1`` := the two
neighbouring node indices; ``f`` := the weight of ``i1`` (``1 - f`` that of ``i0``).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import torch


class Corners(NamedTuple):
    """The nodes around N query points and their multilinear weights.

    Attributes:
        index: ``(N, C)`` long flat node indices, ``C = 2 ** (number of interpolated dimensions)``.
        weight: ``(N, C)`` weights, non-negative, summing to one along ``C``.
    """

    index: torch.Tensor
    weight: torch.Tensor


@dataclass(frozen=True)
class UniformGrid:
    """A uniform grid: ``size[d]`` nodes from ``low[d]`` every ``spacing[d]`` in dimension ``d``.

    A periodic dimension's nodes cover one period ``size[d] * spacing[d]`` (the node after the last is the
    first again). Dimensions listed in ``exact`` always receive coordinates on nodes (heading and velocity,
    whose lattice the spacing divides); they are looked up, not interpolated, which halves the corners per
    such dimension.
    """

    low: tuple[float, ...]
    spacing: tuple[float, ...]
    size: tuple[int, ...]
    periodic: tuple[bool, ...]
    exact: tuple[bool, ...] = ()

    def __post_init__(self):
        d = len(self.size)
        if not (len(self.low) == len(self.spacing) == len(self.periodic) == d):
            raise ValueError(f"UniformGrid: low, spacing, size, periodic must have one entry per dimension ({d})")
        if not self.exact:
            object.__setattr__(self, "exact", (False,) * d)
        for k, (h, n) in enumerate(zip(self.spacing, self.size)):
            if not (h > 0 and math.isfinite(h)):
                raise ValueError(f"UniformGrid: spacing[{k}] must be positive and finite, got {h}")
            if n < 1:
                raise ValueError(f"UniformGrid: size[{k}] must be at least 1, got {n}")

    @property
    def ndim(self) -> int:
        return len(self.size)

    @property
    def n_nodes(self) -> int:
        return math.prod(self.size)

    @property
    def n_corners(self) -> int:
        return 2 ** sum(not e for e in self.exact)

    def node_coords(self, dtype: torch.dtype = torch.float64) -> torch.Tensor:
        """Coordinates of every node in flat-index order, ``(M, d)``."""
        axes = [torch.arange(n, dtype=dtype) * h + lo for lo, h, n in zip(self.low, self.spacing, self.size)]
        return torch.stack(torch.meshgrid(*axes, indexing="ij"), dim=-1).reshape(-1, self.ndim)

    def locate(self, coords: torch.Tensor, size: torch.Tensor | None = None) -> Corners:
        """Corners and weights of query points.

        Args:
            coords: ``(N, d)`` query coordinates (any float dtype).
            size: optional ``(N, d)`` per-query node counts overriding ``self.size`` (grids of several shapes
                that share ``low`` and ``spacing``, e.g. straight and turn tiles); flat indices then follow
                each query's own shape.
        Returns:
            ``Corners`` with ``index`` in ``[0, prod(size))`` of each query's grid.
        """
        return locate(coords, self.low, self.spacing, self.size if size is None else size, self.periodic, self.exact)


def _strides(size: Sequence[int] | torch.Tensor) -> list:
    d = len(size) if not isinstance(size, torch.Tensor) else size.shape[-1]
    strides = [1] * d
    for k in range(d - 2, -1, -1):
        strides[k] = strides[k + 1] * (size[k + 1] if not isinstance(size, torch.Tensor) else size[:, k + 1])
    return strides


@functools.lru_cache(maxsize=64)
def _blocks(low: tuple, spacing: tuple, size: tuple | None, periodic: tuple, exact: tuple, dtype: torch.dtype):
    """``locate``'s constants for one grid (made once): ``low`` and ``spacing`` as tensors, and per block of columns
    (the ordinary dimensions, then the periodic ones) ``(periodic, columns, their index, node counts and strides
    of a fixed size or None)``."""
    strides = _strides(size) if size is not None else None
    blocks = []
    for wrap in (False, True):
        cols = tuple(d for d in range(len(low)) if bool(periodic[d]) == wrap)
        if cols:
            fixed = None if size is None else (
                torch.tensor([size[d] for d in cols], dtype=dtype),
                torch.tensor([float(strides[d]) for d in cols], dtype=torch.float64))
            blocks.append((wrap, cols, torch.tensor(cols), fixed))
    return torch.tensor(low, dtype=dtype), torch.tensor(spacing, dtype=dtype), blocks


def per_query_strides(size: torch.Tensor) -> torch.Tensor:
    """``(N, d)`` float64 flat-index strides of per-query grid sizes ``(N, d)`` (C order: the last dimension's is 1)."""
    ones = torch.ones(len(size), 1, dtype=torch.float64)
    if size.shape[1] == 1:
        return ones
    return torch.cat([size[:, 1:].to(torch.float64).flip(1).cumprod(1).flip(1), ones], dim=1)


def locate(
    coords: torch.Tensor,
    low: Sequence[float],
    spacing: Sequence[float],
    size: Sequence[int] | torch.Tensor,
    periodic: Sequence[bool],
    exact: Sequence[bool],
) -> Corners:
    """Functional form of ``UniformGrid.locate``; ``size`` is a tuple or an ``(N, d)`` tensor of per-query node
    counts."""
    per_query = isinstance(size, torch.Tensor)
    dims, dtype = coords.shape[1], coords.dtype
    low_t, spacing_t, blocks = _blocks(tuple(low), tuple(spacing), None if per_query else tuple(size),
                                       tuple(bool(p) for p in periodic), tuple(bool(e) for e in exact), dtype)
    # the same elementwise arithmetic as one dimension at a time, on blocks of columns (the ordinary dimensions
    # together, then the periodic ones); node indices are exact integers in float64 (int64 arithmetic is slow on
    # CPU), converted once at the end
    t_all = (coords - low_t) / spacing_t
    if per_query:
        n_all = size.to(dtype)
        stride_all = per_query_strides(size)
    offsets: list = [None] * dims  # (low, high) node offsets of each dimension, in float64
    fracs: list = [None] * dims
    for wrap, cols, pick, fixed in blocks:
        t = t_all.index_select(1, pick)
        n, stride = (n_all.index_select(1, pick), stride_all.index_select(1, pick)) if fixed is None else fixed
        if wrap:
            t = torch.remainder(t, n)
            i0 = torch.floor(t)
            f = t - i0
            i0 = torch.remainder(i0, n)  # t just below n can round up to n
            i1 = torch.remainder(i0 + 1, n)
        else:
            t = torch.minimum(t.clamp(min=0), n - 1)
            i0 = torch.minimum(torch.floor(t), torch.clamp(n - 2, min=0))
            f = t - i0
            i1 = torch.minimum(i0 + 1, n - 1)
        lo, hi = i0.to(torch.float64) * stride, i1.to(torch.float64) * stride
        near = torch.where(f >= 0.5, hi, lo) if any(exact[d] for d in cols) else None
        for j, d in enumerate(cols):
            if exact[d]:
                offsets[d] = (near[:, j], None)
            else:
                offsets[d], fracs[d] = (lo[:, j], hi[:, j]), f[:, j]
    base = None
    for d in range(dims):
        if fracs[d] is None:
            base = offsets[d][0] if base is None else base + offsets[d][0]
    # corners in ``itertools.product((0, 1), ...)`` order over the interpolated dimensions (the first one's bit
    # most significant), built by broadcasting: one (N, 2) pair of node offsets and weights per dimension
    index = (torch.zeros(len(coords), dtype=torch.float64) if base is None else base)[:, None]
    weight = None
    for d in range(dims):
        if fracs[d] is None:
            continue
        index = (index[:, :, None] + torch.stack(offsets[d], dim=1)[:, None, :]).flatten(1)
        w = torch.stack([1.0 - fracs[d], fracs[d]], dim=1)
        weight = w if weight is None else (weight[:, :, None] * w[:, None, :]).flatten(1)
    if weight is None:  # every dimension exact: one corner
        weight = torch.ones_like(coords[:, :1])
    return Corners(index.long(), weight)


class PlanarLocator:
    """``locate`` for grids of a few shapes (``sizes (T, d)``, one row per shape) that share ``low``, ``spacing``,
    ``periodic`` and ``exact``, whose interpolated dimensions are the first two (ordinary, not periodic) and whose
    exact dimensions have the same node counts in every shape: the tile grids of straights and turns, ``(x, y)``
    interpolated, heading and velocity looked up. For coordinates on nodes in the exact dimensions (their contract,
    ``UniformGrid``), the same corners and weights as ``locate`` with per-query sizes, bit for bit: the same
    arithmetic in ``x`` and ``y``; in the exact dimensions each coordinate's nearest node, rounded (``locate``
    takes the upper node from a fraction of one half, which on a node is the same one). In a fraction of its time:
    the option executor calls it for every car at every step.
    """

    def __init__(self, low: Sequence[float], spacing: Sequence[float], sizes: torch.Tensor,
                 periodic: Sequence[bool], exact: Sequence[bool]):
        if not self.supports(sizes, periodic, exact):
            raise ValueError("PlanarLocator: the first two dimensions must be interpolated and not periodic, the "
                             "others exact with one node count for every shape")
        self.low, self.spacing = torch.tensor(low, dtype=torch.float64), torch.tensor(spacing, dtype=torch.float64)
        size = sizes.to(torch.float64)
        strides = per_query_strides(sizes)
        # per shape (a column each): the last node and the last cell's low node of x and y, and their strides
        self.columns = torch.cat([size[:, :2] - 1, torch.clamp(size[:, :2] - 2, min=0), strides[:, :2]], dim=1).t()
        self.columns = self.columns.contiguous()
        # the exact dimensions: (periodic, node count, stride), the same for every shape
        self.exact = [(bool(p), float(n), float(st)) for p, n, st in zip(periodic[2:], size[0, 2:], strides[0, 2:])]

    @staticmethod
    def supports(sizes: torch.Tensor, periodic: Sequence[bool], exact: Sequence[bool]) -> bool:
        d = len(exact)
        return (d >= 2 and sizes.shape[1] == d and not any(exact[:2]) and not any(periodic[:2]) and all(exact[2:])
                and bool((sizes[:, 2:] == sizes[:1, 2:]).all()))

    def __call__(self, coords: torch.Tensor, shape: torch.Tensor) -> Corners:
        """Corners ``(N, 4)`` of ``coords (N, d)`` (float64), query ``n`` on the grid of shape ``shape[n]`` (long).
        Column by column on ``(N,)`` vectors, each operation a plain pass over contiguous memory (broadcasts over
        ``(N, 2, 2)`` blocks took some 3x longer here)."""
        t = ((coords - self.low) / self.spacing).t()  # (d, N)
        last_x, last_y, low_x, low_y, stride_x, stride_y = self.columns.index_select(1, shape)
        tx = torch.minimum(t[0].clamp(min=0), last_x)
        ty = torch.minimum(t[1].clamp(min=0), last_y)
        ix = torch.minimum(torch.floor(tx), low_x)
        iy = torch.minimum(torch.floor(ty), low_y)
        fx, fy = tx - ix, ty - iy
        x0, x1 = ix * stride_x, torch.minimum(ix + 1, last_x) * stride_x
        y0, y1 = iy * stride_y, torch.minimum(iy + 1, last_y) * stride_y
        base = None  # the exact dimensions' nodes: each coordinate's nearest, wrapped where periodic, else clamped
        for k, (periodic, n, stride) in enumerate(self.exact):  # a loop over dimensions
            near = torch.round(t[2 + k])
            # wrapped by floor: exact on whole numbers (the same as torch.remainder, in fewer cycles)
            near = near - n * torch.floor(near / n) if periodic else near.clamp_(0, n - 1)
            base = near * stride if base is None else base + near * stride
        if base is None:  # a plain (x, y) grid
            base = torch.zeros_like(tx)
        index = torch.stack([base + x0 + y0, base + x0 + y1, base + x1 + y0, base + x1 + y1], dim=1)
        wx, wy = 1.0 - fx, 1.0 - fy
        return Corners(index.long(), torch.stack([wx * wy, wx * fy, fx * wy, fx * fy], dim=1))


def interpolate(table: torch.Tensor, corners: Corners, batch: torch.Tensor | None = None) -> torch.Tensor:
    """Multilinear interpolation of value tables.

    Args:
        table: ``(B, M, *F)``: B tables over M nodes with trailing features F (e.g. actions).
        corners: from ``locate``, ``(N, C)``.
        batch: optional ``(N,)`` long: query n reads table ``batch[n]`` only.
    Returns:
        ``(N, *F)`` when ``batch`` is given, else ``(B, N, *F)``.
    """
    b, m = table.shape[:2]
    feat = table.shape[2:]
    n, c = corners.index.shape
    w = corners.weight.to(table.dtype)
    # index_select, not advanced indexing: on CPU it is some 30x faster for these gathers
    if batch is not None:
        flat = table.reshape(b * m, *feat)
        values = flat.index_select(0, (batch[:, None] * m + corners.index).reshape(-1)).view(n, c, *feat)
        return (values * w.reshape(n, c, *([1] * len(feat)))).sum(1)
    values = table.index_select(1, corners.index.reshape(-1)).view(b, n, c, *feat)
    return (values * w.reshape(1, n, c, *([1] * len(feat)))).sum(2)


def entry_sums(entry: torch.Tensor, weight: torch.Tensor, values: torch.Tensor
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Reduce weighted contributions to the distinct entries they touch (for explicit, stable reductions of
    simultaneous updates, instead of a plain ``index_add_`` sum).

    Args:
        entry: ``(K,)`` long flat entry of each contribution (e.g. ``node * n_actions + action``).
        weight: ``(K,)`` non-negative weights.
        values: ``(..., K)`` the contributions' values.
    Returns:
        ``(unique, total, sums)``: the distinct entries ``(U,)`` with a positive total weight, their total weight
        ``sum_i w_i`` ``(U,)`` and weighted sums ``sum_i w_i v_i`` ``(..., U)``.
    """
    unique, inverse = torch.unique(entry, return_inverse=True)
    total = torch.zeros(len(unique), dtype=weight.dtype).index_add_(0, inverse, weight)
    sums = torch.zeros(*values.shape[:-1], len(unique), dtype=values.dtype)
    sums.index_add_(values.dim() - 1, inverse, values * weight.to(values.dtype))
    hit = total > 0
    return unique[hit], total[hit], sums[..., hit]
