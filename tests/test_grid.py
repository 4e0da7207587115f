"""Uniform grids: locate and interpolate against grid_sample and manual wraps; entry_sums against a loop."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from ta_torch.grid import UniformGrid, interpolate, locate

DTYPE = torch.float64


def _gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def random_coords(grid: UniformGrid, n: int, gen: torch.Generator, overshoot: float = 0.3) -> torch.Tensor:
    """Query points over the grid's box widened by ``overshoot`` of its extent on each side (clamped region)."""
    low = torch.tensor(grid.low, dtype=DTYPE)
    extent = torch.tensor([h * max(s - 1, 1) for h, s in zip(grid.spacing, grid.size)], dtype=DTYPE)
    u = torch.rand(n, grid.ndim, generator=gen, dtype=DTYPE) * (1 + 2 * overshoot) - overshoot
    return low + u * extent


def sample_grid_sample(table: torch.Tensor, grid: UniformGrid, coords: torch.Tensor) -> torch.Tensor:
    """Reference: ``F.grid_sample`` (bilinear, align_corners=True, border) of a ``(1, M, C)`` table -> ``(N, C)``."""
    channels = table.shape[-1]
    image = table[0].t().reshape(1, channels, *grid.size)  # (1, C, D?, H, W), C order matches the flat index
    normalised = [
        2 * (coords[:, d] - grid.low[d]) / (grid.spacing[d] * (grid.size[d] - 1)) - 1 for d in range(grid.ndim)
    ]
    points = torch.stack(normalised[::-1], dim=-1)  # grid_sample wants (x, y[, z]) = (last dim, ..., first dim)
    points = points.reshape(1, *([1] * (grid.ndim - 1)), -1, grid.ndim)
    out = F.grid_sample(image, points, mode="bilinear", padding_mode="border", align_corners=True)
    return out.reshape(channels, -1).t()


GRIDS = {
    "2d": UniformGrid(low=(-1.0, 0.5), spacing=(0.25, 0.1), size=(5, 7), periodic=(False, False)),
    "3d": UniformGrid(low=(0.0, -0.5, 2.0), spacing=(0.05, 0.1, 0.5), size=(6, 4, 5), periodic=(False,) * 3),
}


@pytest.mark.parametrize("name", sorted(GRIDS))
def test_matches_grid_sample(name):
    grid, gen = GRIDS[name], _gen(1)
    table = torch.randn(1, grid.n_nodes, 5, generator=gen, dtype=DTYPE)
    coords = random_coords(grid, 2000, gen)
    got = interpolate(table, grid.locate(coords))[0]
    torch.testing.assert_close(got, sample_grid_sample(table, grid, coords), atol=1e-12, rtol=0)


def test_exact_at_nodes_and_weights_are_convex():
    grid = UniformGrid(low=(0.0, -0.5, -math.pi), spacing=(0.05, 0.05, math.radians(10)), size=(21, 21, 36),
                       periodic=(False, False, True))
    gen = _gen(2)
    table = torch.randn(3, grid.n_nodes, 4, generator=gen, dtype=DTYPE)
    nodes = grid.node_coords()
    torch.testing.assert_close(interpolate(table, grid.locate(nodes)), table, atol=1e-12, rtol=0)
    corners = grid.locate(random_coords(grid, 5000, gen))
    assert corners.index.shape == corners.weight.shape == (5000, 8)
    assert bool((corners.weight >= 0).all())
    torch.testing.assert_close(corners.weight.sum(1), torch.ones(5000, dtype=DTYPE), atol=1e-12, rtol=0)
    assert bool((corners.index >= 0).all()) and bool((corners.index < grid.n_nodes).all())


def test_periodic_dimension_wraps():
    period_nodes, spacing = 8, 0.5
    grid = UniformGrid(low=(0.0, -2.0), spacing=(0.2, spacing), size=(6, period_nodes), periodic=(False, True))
    gen = _gen(3)
    table = torch.randn(2, grid.n_nodes, 3, generator=gen, dtype=DTYPE)
    # The same table with the first column repeated after the last, on an ordinary grid one node longer.
    image = table.reshape(2, 6, period_nodes, 3)
    wrapped_table = torch.cat([image, image[:, :, :1]], dim=2).reshape(2, -1, 3)
    wrapped = UniformGrid(low=grid.low, spacing=grid.spacing, size=(6, period_nodes + 1), periodic=(False, False))
    coords = random_coords(grid, 3000, gen)
    coords[:, 1] = -2.0 + (torch.rand(3000, generator=gen, dtype=DTYPE) * 6 - 3) * period_nodes * spacing
    folded = coords.clone()
    folded[:, 1] = -2.0 + torch.remainder(coords[:, 1] + 2.0, period_nodes * spacing)
    want = interpolate(wrapped_table, wrapped.locate(folded))
    torch.testing.assert_close(interpolate(table, grid.locate(coords)), want, atol=1e-12, rtol=0)


def test_exact_dimensions_read_the_node_value():
    heading_step = math.radians(10)
    interp = UniformGrid(low=(0.0, -math.pi, 0.0), spacing=(0.05, heading_step, 0.1), size=(11, 36, 5),
                         periodic=(False, True, False))
    exact = UniformGrid(low=interp.low, spacing=interp.spacing, size=interp.size, periodic=interp.periodic,
                        exact=(False, True, True))
    assert exact.n_corners == 2 and interp.n_corners == 8
    gen = _gen(4)
    table = torch.randn(2, interp.n_nodes, 9, generator=gen, dtype=DTYPE)
    n = 2000
    x = torch.rand(n, generator=gen, dtype=DTYPE) * 0.6 - 0.05
    heading = torch.randint(-18, 18, (n,), generator=gen).double() * heading_step
    speed = torch.randint(0, 5, (n,), generator=gen).double() / 10
    on_nodes = torch.stack([x, heading, speed], dim=1)
    want = interpolate(table, interp.locate(on_nodes))
    torch.testing.assert_close(interpolate(table, exact.locate(on_nodes)), want, atol=1e-12, rtol=0)
    # Off the lattice by less than half a spacing, an exact dimension still reads the nearest node.
    jitter = torch.stack([torch.zeros(n, dtype=DTYPE), (torch.rand(n, generator=gen, dtype=DTYPE) - 0.5) * 0.8
                          * heading_step, (torch.rand(n, generator=gen, dtype=DTYPE) - 0.5) * 0.08], dim=1)
    torch.testing.assert_close(interpolate(table, exact.locate(on_nodes + jitter)), want, atol=1e-12, rtol=0)


def test_per_query_size_matches_separate_grids():
    low, spacing = (0.0, -0.5), (0.1, 0.1)
    sizes = [(5, 7), (9, 7)]
    grids = [UniformGrid(low, spacing, s, (False, False)) for s in sizes]
    gen = _gen(5)
    m_max = max(g.n_nodes for g in grids)
    table = torch.randn(2, m_max, 3, generator=gen, dtype=DTYPE)
    n = 1000
    batch = torch.randint(0, 2, (n,), generator=gen)
    coords = random_coords(grids[1], n, gen)
    size = torch.tensor(sizes)[batch]
    got = interpolate(table, locate(coords, low, spacing, size, (False, False), (False, False)), batch=batch)
    for b, grid in enumerate(grids):
        mask = batch == b
        want = interpolate(table[b : b + 1, : grid.n_nodes], grid.locate(coords[mask]))[0]
        torch.testing.assert_close(got[mask], want, atol=1e-12, rtol=0)
    via_method = grids[0].locate(coords, size=size)
    torch.testing.assert_close(interpolate(table, via_method, batch=batch), got, atol=0, rtol=0)


def test_interpolate_with_batch_index_reads_one_table_per_query():
    grid = GRIDS["3d"]
    gen = _gen(6)
    table = torch.randn(4, grid.n_nodes, 9, generator=gen, dtype=DTYPE)
    coords = random_coords(grid, 500, gen)
    batch = torch.randint(0, 4, (500,), generator=gen)
    corners = grid.locate(coords)
    every = interpolate(table, corners)  # (B, N, A)
    got = interpolate(table, corners, batch=batch)
    torch.testing.assert_close(got, every[batch, torch.arange(500)], atol=1e-12, rtol=0)


def _dot(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a * b).sum())


def test_single_node_dimension_is_constant():
    grid = UniformGrid(low=(0.0, 0.0), spacing=(1.0, 0.5), size=(1, 4), periodic=(False, False))
    table = torch.arange(4, dtype=DTYPE).reshape(1, 4)
    coords = torch.tensor([[5.0, 0.25], [-3.0, 2.0]], dtype=DTYPE)
    torch.testing.assert_close(interpolate(table, grid.locate(coords)), torch.tensor([[0.5, 3.0]], dtype=DTYPE))


def test_entry_sums_reduce_repeated_entries_like_a_loop():
    from ta_torch.grid import entry_sums

    gen = torch.Generator().manual_seed(4)
    entry = torch.randint(0, 12, (300,), generator=gen)
    weight = torch.rand(300, generator=gen)
    weight[entry == 5] = 0.0  # an entry touched with no weight is not returned
    values = torch.randn(2, 3, 300, generator=gen)
    unique, total, sums = entry_sums(entry, weight, values)
    assert 5 not in unique.tolist()
    for j, e in enumerate(unique.tolist()):
        mine = entry == e
        assert torch.allclose(total[j], weight[mine].sum())
        assert torch.allclose(sums[..., j], (values[..., mine] * weight[mine]).sum(-1), atol=1e-5)
    assert len(unique) == len({e for e, w in zip(entry.tolist(), weight.tolist()) if w > 0})


def _corners_by_loop(coords, low, spacing, size, periodic, exact):
    """The plain form of ``locate``'s corners: a loop over corners in ``itertools.product`` order."""
    import itertools

    from ta_torch.grid import _strides

    per_query = isinstance(size, torch.Tensor)
    lows, highs, fracs = [], [], []
    for d in range(coords.shape[1]):
        n = size[:, d] if per_query else size[d]
        t = (coords[:, d] - low[d]) / spacing[d]
        if periodic[d]:
            t = torch.remainder(t, n)
            i0 = torch.floor(t)
            f = t - i0
            i0 = torch.remainder(i0, n).long()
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
    base = sum(lows[d] * strides[d] for d in range(len(lows)) if fracs[d] is None)
    interp = [d for d in range(len(lows)) if fracs[d] is not None]
    indices, weights = [], []
    for corner in itertools.product((0, 1), repeat=len(interp)):
        index = base
        weight = torch.ones_like(coords[:, 0])
        for bit, d in zip(corner, interp):
            index = index + (highs[d] if bit else lows[d]) * strides[d]
            weight = weight * (fracs[d] if bit else 1.0 - fracs[d])
        indices.append(index + torch.zeros_like(lows[0]))
        weights.append(weight)
    return torch.stack(indices, dim=1), torch.stack(weights, dim=1)


@pytest.mark.parametrize("exact", [(False, False, True, True), (False, False, False, False), (True, True, True, True),
                                   (False, True, False, True)])
@pytest.mark.parametrize("per_query", [False, True])
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_broadcast_corners_match_the_corner_loop_bit_for_bit(exact, per_query, dtype):
    """``locate``'s blocks of columns and broadcast corners: the numbers of one dimension and one corner at a time."""
    gen = torch.Generator().manual_seed(3)
    low, spacing, periodic = (0.0, -0.5, -math.pi, 0.0), (0.05, 0.05, math.radians(10.0), 0.1), (False, False, True, False)
    n = 500
    coords = torch.stack([torch.rand(n, generator=gen, dtype=torch.float64) * 2.4 - 0.2,
                          torch.rand(n, generator=gen, dtype=torch.float64) * 2.4 - 0.7,
                          torch.randint(-20, 20, (n,), generator=gen).double() * math.radians(10.0),
                          torch.randint(0, 5, (n,), generator=gen).double() * 0.1], dim=1)
    coords[:50, :2] = torch.round(coords[:50, :2] / 0.05) * 0.05  # on grid lines
    coords = coords.to(dtype)
    size = (21, 21, 36, 5)
    if per_query:
        size = torch.tensor([[21, 21, 36, 5], [41, 41, 36, 5]])[torch.randint(0, 2, (n,), generator=gen)]
    index, weight = _corners_by_loop(coords, low, spacing, size, periodic, exact)
    got = locate(coords, low, spacing, size, periodic, exact)
    assert torch.equal(got.index, index)
    assert got.weight.dtype == weight.dtype and torch.equal(got.weight, weight)


def test_planar_locator_matches_locate_bit_for_bit():
    """``PlanarLocator`` (the executor's fast path for the tile grids) gives ``locate``'s corners and weights with
    per-query sizes, bit for bit, for coordinates on nodes in the exact dimensions: inside, outside and on grid
    lines in x and y, headings around the whole circle and beyond, speeds past both ends; it refuses grids whose
    pattern it does not cover."""
    from ta_torch.grid import PlanarLocator

    gen = torch.Generator().manual_seed(4)
    low, spacing = (0.0, -0.5, -math.pi, 0.0), (0.05, 0.05, math.radians(10.0), 0.1)
    periodic, exact = (False, False, True, False), (False, False, True, True)
    sizes = torch.tensor([[21, 21, 36, 5], [41, 41, 36, 5]])
    n = 4000
    coords = torch.stack([torch.rand(n, generator=gen, dtype=torch.float64) * 2.6 - 0.3,
                          torch.rand(n, generator=gen, dtype=torch.float64) * 2.6 - 0.8,
                          torch.randint(-40, 40, (n,), generator=gen).double() * math.radians(10.0),
                          torch.randint(-1, 7, (n,), generator=gen).double() * 0.1], dim=1)
    coords[:500, :2] = torch.round(coords[:500, :2] / 0.05) * 0.05  # on grid lines
    shape = torch.randint(0, 2, (n,), generator=gen)
    want = locate(coords, low, spacing, sizes[shape], periodic, exact)
    got = PlanarLocator(low, spacing, sizes, periodic, exact)(coords, shape)
    assert torch.equal(got.index, want.index) and torch.equal(got.weight, want.weight)
    planar = torch.tensor([[21, 21], [41, 41], [5, 9]])  # no exact dimension, three shapes
    shape = torch.randint(0, 3, (n,), generator=gen)
    want = locate(coords[:, :2], low[:2], spacing[:2], planar[shape], (False, False), (False, False))
    got = PlanarLocator(low[:2], spacing[:2], planar, (False, False), (False, False))(coords[:, :2], shape)
    assert torch.equal(got.index, want.index) and torch.equal(got.weight, want.weight)
    for bad_periodic, bad_exact, bad_sizes in (((True, False, True, False), exact, sizes),
                                              (periodic, (False, True, True, True), sizes),
                                              (periodic, exact, torch.tensor([[21, 21, 36, 5], [41, 41, 18, 5]]))):
        assert not PlanarLocator.supports(bad_sizes, bad_periodic, bad_exact)
        with pytest.raises(ValueError, match="PlanarLocator"):
            PlanarLocator(low, spacing, bad_sizes, bad_periodic, bad_exact)
