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


def locate(
    coords: torch.Tensor,
    low: Sequence[float],
    spacing: Sequence[float],
    size: Sequence[int] | torch.Tensor,
    periodic: Sequence[bool],
    exact: Sequence[bool],
) -> Corners:
    """Functional form of ``UniformGrid.locate``; ``size`` is a tuple or an ``(N, d)`` long tensor."""
    per_query = isinstance(size, torch.Tensor)
    lows, highs, fracs = [], [], []
    for d in range(coords.shape[1]):
        n = size[:, d] if per_query else size[d]
        t = (coords[:, d] - low[d]) / spacing[d]
        if periodic[d]:
            t = torch.remainder(t, n)
            i0 = torch.floor(t)
            f = t - i0
            i0 = torch.remainder(i0, n).long()  # t just below n can round up to n
            i1 = torch.remainder(i0 + 1, n)
        else:
            t = torch.minimum(t.clamp(min=0), n - 1) if per_query else t.clamp(0, n - 1)
            top = torch.clamp(n - 2, min=0) if per_query else max(n - 2, 0)
            i0 = torch.minimum(torch.floor(t), top) if per_query else torch.floor(t).clamp(max=top)
            f = t - i0
            i0 = i0.long()
            i1 = torch.minimum(i0 + 1, n - 1) if per_query else (i0 + 1).clamp(max=n - 1)
        if exact[d]:
            near = torch.where(f >= 0.5, i1, i0)
            lows.append(near), highs.append(near), fracs.append(None)
        else:
            lows.append(i0), highs.append(i1), fracs.append(f)
    strides = _strides(size)
    exact_dims = [d for d in range(len(lows)) if fracs[d] is None]
    base = None
    for d in exact_dims:
        term = lows[d] * strides[d]
        base = term if base is None else base + term
    # corners in ``itertools.product((0, 1), ...)`` order over the interpolated dimensions (the first one's bit
    # most significant), built by broadcasting: one (N, 2) pair of node offsets and weights per dimension
    index = (torch.zeros_like(lows[0]) if base is None else base)[:, None]
    weight = None
    for d in range(len(lows)):
        if fracs[d] is None:
            continue
        pair = torch.stack([lows[d] * strides[d], highs[d] * strides[d]], dim=1)  # (N, 2)
        index = (index[:, :, None] + pair[:, None, :]).flatten(1)
        w = torch.stack([1.0 - fracs[d], fracs[d]], dim=1)
        weight = w if weight is None else (weight[:, :, None] * w[:, None, :]).flatten(1)
    if weight is None:  # every dimension exact: one corner
        weight = torch.ones_like(coords[:, :1])
    return Corners(index, weight)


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
