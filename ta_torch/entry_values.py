"""Values over entry states: the abstract MDP solved at every entry node of the option model, for the lap's argmin.

The paper's completion value ``C(k, c, g)`` is one number per goal cell: a mean over the states a car can enter
tile ``k`` with through cell ``c``. Two entry states of a cell can differ by several steps to the finish (a car on
the centre line or drifting to the wall), and an argmin over such means cannot tell them apart. Here the abstract
values are kept per entry state instead, on the grid nodes of the option model's entry band (``option_model``),
and read at a car's state by the same multilinear interpolation as the options' own values:

    Q_k(n, g) = steps_g(n) + onward_k(n, g)
    onward_k(n, g) = 0                      option g from node n crossed the finish line
                   = failure_cost           it was cut off (or not run: it cannot finish in time)
                   = W_{k+1}(s'_g(n))       it went on into tile k + 1 at s'_g(n)
    W_k(n) = min_g Q_k(n, g)

``steps_g(n)`` is the steps option g took from node n on tile k's context (the model's ``steps`` column: what the
option did, not its learned estimate), and ``W_{k+1}(s')`` interpolates ``W_{k+1}`` over the corners of ``s'`` (in
x and y; heading and speed are on the grid's lattice). A track only leads forward, so one backward pass over its
tiles solves this model exactly (``solve_entry_values``): this is the hierarchically optimal value of the model,
where the cell completion is the recursively optimal one of the paper (the exit state of an option matters to what
follows, not only its cell).

A car entering tile ``k`` at state ``s`` scores each option ``sum_c w_c Q_k(n_c, g)`` over the corners ``n_c`` of
``s`` with weights ``w_c`` (``EntryValues.parts``): read from the tables, no option is run. Corners outside the
table (none, for states that enter a tile from the previous one; ``entry_band`` holds every corner) are left out
and the weights of the others rescaled; a state with no corner in the table scores ``failure_cost`` for every
option.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

import ta_torch.fused as fused
import ta_torch.fused_kernels as kernels
from ta_torch.model_keys import decode_corners, mirror_nodes
from ta_torch.option_model import FINISHED, GOING, ContextModel, OptionModelError, next_mirrored, tile_context
from ta_torch.track import Track


@dataclass
class _Landings:
    """Every row's outcomes of one context table, flattened over (row, option): ``code, steps (P,)`` with
    ``P = R * G``, and for the runs that went on the corners of their end state in the next tile's grid,
    ``node (P, C)`` and ``weight (P, C)`` (0 for the others)."""

    code: torch.Tensor
    steps: torch.Tensor
    node: torch.Tensor
    weight: torch.Tensor


def landings(table: ContextModel, pos: torch.Tensor) -> _Landings:
    """``_Landings`` of rows ``pos (n,)`` of ``table``, flattened over ``(n, G)``."""
    code = table.outcomes.get("code", pos).reshape(-1)
    steps = table.outcomes.get("steps", pos).reshape(-1).float()
    key = table.outcomes.get("next_key", pos).reshape(-1)
    offset = table.outcomes.get("next_offset", pos).reshape(-1, 2)
    going = code == GOING
    if table.track.n_tiles > 1:
        corners = decode_corners(key, offset, table.next_set.grid)
        node, weight = corners.index, corners.weight.float() * going[:, None]
    else:  # a finish context: nothing goes on
        node, weight = torch.zeros(len(code), 1, dtype=torch.long), torch.zeros(len(code), 1)
    return _Landings(code, steps, node, weight)


@dataclass
class EntryValues:
    """``W_k`` over the rows of each tile's context table and how to read ``Q_k(s, g)`` at any entry state.

    Attributes:
        tables: the option model's context tables by name (``option_model.ContextModel``).
        context: ``(K,)`` names: tile ``k``'s context (``option_model.tile_context``).
        values: ``(K, R + 1)`` float32: ``W_k`` at row ``r`` of tile ``k``'s table (``R``: the most rows of a
            table), NaN past a table's rows; the last column is always NaN (the row of a node not in a table).
        failure_cost: the cost of an option that was cut off or could not finish in time.
        mirrored: ``(K,)`` whether tile ``k``'s table holds its end states mirrored (``next_mirrored``).
        n_rows: the rows of each table these values cover (a table may grow later; its new rows are not read).
        names, context_id: the contexts in order and each tile's index among them; landing_groups, landing_group:
            the distinct (successor's context, mirrored) of the tiles and each tile's index among them.
    """

    tables: dict[str, ContextModel]
    context: list[str]
    values: torch.Tensor
    failure_cost: float
    mirrored: list[bool]
    n_rows: dict[str, int] = field(default_factory=dict)
    names: list[str] = field(init=False)
    context_id: torch.Tensor = field(init=False, repr=False)
    landing_groups: list[tuple[str, bool]] = field(init=False)
    landing_group: torch.Tensor = field(init=False, repr=False)
    _row_of: dict[str, torch.Tensor] = field(default_factory=dict, repr=False)
    _mirror: dict[str, torch.Tensor] = field(default_factory=dict, repr=False)

    def __post_init__(self):
        # per tile: its context's index in ``names``, and the index in ``landing_groups`` of (its successor's
        # context, whether its end states are mirrored): the groups the batched reads loop over
        self.names = sorted(self.tables)
        self.context_id = torch.tensor([self.names.index(c) for c in self.context])
        following = [(self.context[k + 1] if k + 1 < len(self.context) else "", self.mirrored[k])
                     for k in range(len(self.context))]
        self.landing_groups = sorted(set(following))
        self.landing_group = torch.tensor([self.landing_groups.index(f) for f in following])
        for name, table in self.tables.items():  # every map fixed now: rows a table gains later are not read
            self.n_rows.setdefault(name, len(table.outcomes))
            rows = torch.full((table.grid.n_nodes + 1,), self.values.shape[1] - 1, dtype=torch.long)
            keys = table.outcomes.keys[:self.n_rows[name]]
            rows[keys] = torch.arange(len(keys))  # distinct keys: a plain write
            self._row_of[name] = rows

    @property
    def n_goals(self) -> int:
        return next(iter(self.tables.values())).n_goals

    def finite_values(self) -> torch.Tensor:
        """``W_k`` at every row of every tile's table, flattened (the NaN padding left out)."""
        return torch.cat([self.values[k, :self.n_rows[name]] for k, name in enumerate(self.context)])

    def row_of(self, name: str, mirrored: bool = False) -> torch.Tensor:
        """``(M + 1,)`` long: the row of every grid node of context ``name``'s tile grid in its table, ``R`` (the NaN
        column of ``values``) for a node not in it (and for index ``M``, a padding corner); ``mirrored``: the row of
        each node's mirror image (``model_keys.mirror_nodes``)."""
        rows = self._row_of[name]
        if not mirrored:
            return rows
        if name not in self._mirror:
            grid = self.tables[name].grid
            self._mirror[name] = rows.index_select(0, torch.cat([mirror_nodes(grid), torch.tensor([grid.n_nodes])]))
        return self._mirror[name]

    def onward(self, tile: torch.Tensor, land: _Landings) -> torch.Tensor:
        """``(P,)`` ``onward_k(n, g)`` of the flattened outcomes ``land`` of cars in tiles ``tile (P,)`` (see the
        module docstring)."""
        out = torch.where(land.code == FINISHED, 0.0, self.failure_cost)
        going = (land.code == GOING).nonzero().flatten()
        if len(going):
            here = tile.index_select(0, going)
            nxt = here + 1
            width = self.values.shape[1]
            # the next tiles of these cars may be of several contexts, their end states mirrored or not: a loop over
            # (context, mirrored), batched over cars
            rows = torch.empty_like(land.node.index_select(0, going))
            group = self.landing_group.index_select(0, here)
            for gid in torch.unique(group).tolist():
                name, flip = self.landing_groups[gid]
                of = (group == gid).nonzero().flatten()
                nodes = land.node.index_select(0, going[of])
                rows[of] = self.row_of(name, flip).index_select(0, nodes.reshape(-1)).view(nodes.shape)  # distinct cars
            flat = (nxt[:, None] * width + rows).reshape(-1)
            value = self.values.view(-1).index_select(0, flat).view(rows.shape)
            out = out.index_copy(0, going, read_corners(value, land.weight.index_select(0, going), self.failure_cost))
        return out

    def parts(self, local: torch.Tensor, tile: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """``(steps, onward, known)``: ``sum_c w_c steps_g(n_c)`` and ``sum_c w_c onward_k(n_c, g)``, each ``(N, G)``,
        over the corners ``n_c`` of cars in tiles ``tile (N,)`` at option-frame states ``local (N, 4)``; their sum is
        the interpolated ``Q_k(s, g)``. Corners outside the table are left out (see the module docstring); ``known
        (N,)`` is False for a car with no corner in it (a car re-deciding inside a tile, past the entry band: its
        steps there read 0 and its onward ``failure_cost``)."""
        n, g = local.shape[0], self.n_goals
        steps, onward = torch.empty(n, g), torch.empty(n, g)
        known = torch.empty(n, dtype=torch.bool)
        context = self.context_id.index_select(0, tile)
        for cid in torch.unique(context).tolist():  # a loop over contexts, batched over cars
            name = self.names[cid]
            of = (context == cid).nonzero().flatten()
            table = self.tables[name]
            corners = table.grid.locate(local.index_select(0, of))
            rows = self.row_of(name).index_select(0, corners.index.reshape(-1))  # (m * C,)
            present = rows < self.values.shape[1] - 1
            land = landings(table, torch.where(present, rows, 0))
            c = corners.index.shape[1]
            k = tile.index_select(0, of).repeat_interleave(c * g)
            weight = (corners.weight.float().reshape(-1) * present).view(-1, c)  # (m, C)
            per_corner = torch.stack([land.steps, self.onward(k, land)], 1).view(len(of), c, g, 2)
            w = weight[:, :, None].expand(-1, -1, g).transpose(1, 2)  # (m, G, C)
            both = [read_corners(per_corner[..., i].transpose(1, 2), w, self.failure_cost if i else 0.0)
                    for i in range(2)]
            steps[of], onward[of] = both  # distinct cars: plain writes
            known[of] = weight.sum(1) > 1e-9
        return steps, onward, known


def read_corners(value: torch.Tensor, weight: torch.Tensor, missing: float) -> torch.Tensor:
    """``(..., )`` the weighted mean ``sum_c w_c v_c / sum_c w_c`` over the last dimension of ``value`` and ``weight``
    ``(..., C)``, leaving out corners whose value is NaN; ``missing`` where no corner with weight is left."""
    known = ~torch.isnan(value) & (weight > 0)
    w = torch.where(known, weight, 0.0)
    total = w.sum(-1)
    mean = (torch.where(known, value, 0.0) * w).sum(-1) / total.clamp(min=1e-12)
    return torch.where(total > 1e-9, mean, missing)


def _pair(ev: EntryValues, table: ContextModel, nxt: str, flip: bool, failure_cost: float):
    """``(base (P,), matrix)`` of a tile of ``table``'s context followed by a tile of context ``nxt`` (``""``: the
    finish; ``flip``: the table's end states are the mirror images of the real ones, ``next_mirrored``), over its
    ``P = R * G`` outcomes: ``Q = base + matrix @ W_next``. ``base``: the steps, plus ``failure_cost`` for an option
    cut off, not run, or landing where the next table has no corner; ``matrix``: the sparse ``(P, R')``
    interpolation of ``W_next`` at the outcomes that went on (rows of the others empty), None at the finish."""
    n = ev.n_rows[table.context]
    p = n * table.n_goals
    land = landings(table, torch.arange(n))
    going = land.code == GOING
    if not nxt or not bool(going.any()):
        return torch.where(land.code == FINISHED, land.steps, land.steps + failure_cost), None
    sentinel = ev.values.shape[1] - 1
    rows = ev.row_of(nxt, flip).index_select(0, land.node.reshape(-1)).view(land.node.shape)
    weight = land.weight * (rows < sentinel)
    total = weight.sum(1, keepdim=True)
    ok = going & (total[:, 0] > 1e-9)
    weight = torch.where(ok[:, None], weight / total.clamp(min=1e-12), 0.0)
    rows = torch.where(rows < sentinel, rows, 0)
    crow = torch.cat([torch.zeros(1, dtype=torch.long), (ok.long() * rows.shape[1]).cumsum(0)])
    matrix = torch.sparse_csr_tensor(crow, rows[ok].reshape(-1), weight[ok].reshape(-1), size=(p, sentinel),
                                     check_invariants=False)
    return torch.where(land.code == FINISHED, land.steps, land.steps + failure_cost * ~ok), matrix


def solve_entry_values(track: Track, tables: dict[str, ContextModel], failure_cost: float) -> EntryValues:
    """``W_k`` at every row of each tile's context table, by one backward pass over the tiles (see the module
    docstring). ``tables``: the option model's tables of the track's contexts (``option_model.obtain_model``).

    On the compiled path (numba) the corners of every end state in the next table are found once per pair of
    contexts (a tile's and its successor's; ``fused_kernels.entry_corners``), and a tile is one loop over its
    table's rows and options (``fused_kernels.entry_backup``); on the torch path, per pair of contexts, the
    interpolation of ``W_{k+1}`` at every outcome that went on is one sparse ``(P, R')`` matrix (made once), and a
    tile one sparse matrix-vector product and a min over the options. The two agree up to float rounding."""
    names = [tile_context(track.tiles, k) for k in range(track.n_tiles)]
    missing = sorted(set(names) - set(tables))
    if missing:
        raise OptionModelError(f"option model tables missing for contexts {', '.join(missing)} of track "
                               f"{track.tiles}: build them with option_model.obtain_model")
    width = max(len(tables[n].outcomes) for n in set(names)) + 1
    ev = EntryValues({n: tables[n] for n in set(names)}, names, torch.full((track.n_tiles, width), float("nan")),
                     float(failure_cost), [next_mirrored(track.tiles, k) for k in range(track.n_tiles)])
    compiled = fused.available()
    pairs: dict[tuple[str, str, bool], tuple] = {}
    for k in reversed(range(track.n_tiles)):  # a loop over tiles, batched over every (row, option) of a table
        name, table = names[k], tables[names[k]]
        r, g = ev.n_rows[name], table.n_goals
        nxt = names[k + 1] if k + 1 < track.n_tiles else ""
        pair = (name, nxt, ev.mirrored[k])
        if compiled and nxt:  # the finish (nothing goes on) is the torch path's base alone
            ev.values[k, :r] = _backup_compiled(ev, table, pair, k, failure_cost, pairs)
            continue
        if pair not in pairs:
            pairs[pair] = _pair(ev, table, nxt, ev.mirrored[k], failure_cost)
        base, matrix = pairs[pair]
        q = base
        if matrix is not None:
            w_next = ev.values[k + 1, :-1].nan_to_num(float(failure_cost))  # padding rows: never read
            q = base + torch.mv(matrix, w_next)
        ev.values[k, :r] = q.view(r, g).amin(1)
    return ev


def _backup_compiled(ev: EntryValues, table: ContextModel, pair: tuple[str, str, bool], k: int, failure_cost: float,
                     corners: dict) -> torch.Tensor:
    """``(R,)`` ``W_k`` of tile ``k`` by ``fused_kernels.entry_backup`` (numba); ``pair``: (its context, the next
    tile's, whether its end states are mirrored); ``corners``: the end states' corners in the next table by pair
    (``fused_kernels.entry_corners``), filled on first use."""
    n, g = ev.n_rows[table.context], table.n_goals
    cols = {c: table.outcomes.columns[c][:n].contiguous().numpy() for c in ("code", "steps", "next_key", "next_offset")}
    out = np.empty(n, dtype=np.float32)
    _, nxt, flip = pair
    if pair not in corners:
        grid = table.next_set.grid
        rows, weights = np.empty((n, g, 4), dtype=np.int32), np.empty((n, g, 4), dtype=np.float32)
        kernels.entry_corners(cols["code"], cols["next_key"], cols["next_offset"],
                              np.asarray(grid.spacing[:2], dtype=np.float64), np.asarray(grid.size, dtype=np.int64),
                              ev.row_of(nxt, flip).numpy(), ev.values.shape[1] - 1, rows, weights)
        corners[pair] = (rows, weights)
    rows, weights = corners[pair]
    kernels.entry_backup(cols["code"], cols["steps"], rows, weights, ev.values[k + 1].contiguous().numpy(),
                         float(failure_cost), out)
    return torch.from_numpy(out)


__all__ = ["EntryValues", "landings", "read_corners", "solve_entry_values"]
