"""The second abstract learner: dynamic programming on an abstract model estimated by running the options.

Forward, tile by tile from the start: every option is run from up to ``samples_per_cell`` entry states
of each goal cell reached so far (tile 0: the start state); the outcomes give the next tile's entry states.
Backward, from the finish: ``C(k, c, g)`` is the mean over the samples of cell ``c`` of
``min_g' V_g'(f_{k+1}(s')) + C(k + 1, c', g')`` at each outcome ``(c', s')`` of ``g`` (0 past the finish,
``failure_cost`` when the option is cut off). A track only leads forward, so one backward pass solves the
sampled model exactly (the fixed point Algorithm 1 approaches by sampling).

Relativisation pays twice here. Model samples are snapped to the value grid's nodes, and an option's
outcome from a local entry state depends only on the tile's *context*: its type (a right turn is a mirrored
left turn) and what follows it (a straight, a turn the same or the other way, or the finish). So each
distinct (context, snapped entry state) is simulated once, for all options, and reused by every tile of
that context: on a track of long straights the model costs a few distinct states, not one per tile.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ta_torch.abstract import AbstractPolicy, _check_settings, run_options
from ta_torch.frames import TrackFrames
from ta_torch.options import OptionExecutor, OptionLibrary
from ta_torch.sim import TrackSim
from ta_torch.track import Track, make_track

_SWAP = str.maketrans("LR", "RL")


def tile_context(tiles: str, k: int) -> str:
    """Tile ``k`` and its successor (``F``: the finish) as seen from ``k``'s option frame, e.g. ``"LS"``."""
    pair = tiles[k] + (tiles[k + 1] if k + 1 < len(tiles) else "F")
    return pair.translate(_SWAP) if pair[0] == "R" else pair


class _Context:
    """A two-tile (or one-tile, before the finish) track standing in for every tile of one context."""

    def __init__(self, context: str, library: OptionLibrary):
        self.track = make_track(context.rstrip("F"), closed=False)
        self.sim = TrackSim(self.track)
        self.frames = TrackFrames(self.track)
        self.executor = OptionExecutor(library, self.frames)
        self.grid = library.sets["S" if context[0] == "S" else "L"].grid
        self.keys = torch.empty(0, dtype=torch.long)
        self.table: dict[str, torch.Tensor] = {}

    def append(self, keys: torch.Tensor, outcomes: dict) -> None:
        """Add outcomes of new keys; storage grows by doubling, so appends cost O(1) amortised."""
        n_old, n_new = len(self.keys), len(keys)
        for name, value in outcomes.items():
            store = self.table.get(name)
            if store is None or store.shape[0] < n_old + n_new:
                grown = value.new_empty((max(2 * (n_old + n_new), 64), *value.shape[1:]))
                if store is not None:
                    grown[:n_old] = store[:n_old]
                self.table[name] = store = grown
            store[n_old:n_old + n_new] = value
        self.keys = torch.cat([self.keys, keys])
        self.sorted_keys, self.sort_order = torch.sort(self.keys)

    def lookup(self, keys: torch.Tensor) -> dict:
        pos = self.sort_order[torch.searchsorted(self.sorted_keys, keys)]
        return {name: value.index_select(0, pos) for name, value in self.table.items()}


def snap(local: torch.Tensor, grid, cells: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    """Option-frame states ``(N, 4)`` -> the nearest grid nodes' states (positions on every ``cells``-th node)
    and their flat node index (the key)."""
    idx = [torch.round((local[:, d] - grid.low[d]) / grid.spacing[d]).long() for d in range(4)]
    idx[0], idx[1] = torch.round(idx[0] / cells).long() * cells, torch.round(idx[1] / cells).long() * cells
    idx[0], idx[1] = idx[0].clamp(0, grid.size[0] - 1), idx[1].clamp(0, grid.size[1] - 1)
    idx[2] = torch.remainder(idx[2], grid.size[2])
    key = ((idx[0] * grid.size[1] + idx[1]) * grid.size[2] + idx[2]) * grid.size[3] + idx[3]
    snapped = local.clone()
    snapped[:, 0] = grid.low[0] + idx[0] * grid.spacing[0]
    snapped[:, 1] = grid.low[1] + idx[1] * grid.spacing[1]
    return snapped, key


@dataclass
class AbstractDP:
    """DP on a sampled abstract model (see the module docstring).

    Attributes:
        samples_per_cell: entry states kept per (tile, cell) for the model.
        option_step_limit: an option still running after this many steps is cut off and fails.
        stuck_slack: an option still running this many steps after its true cost predicts is cut off too.
        prune_margin: options slower than the fastest by more than this (steps) are not explored from a sample
            (None: explore all).
        threads: torch threads for this stage (its batches are small: more threads mostly spin).
        snap_cells: model samples sit on every ``snap_cells``-th grid node in x and y (coarser: more reuse).
        failure_cost: cost recorded for a failed option.
        seed: seed of the sample selection.
    """

    samples_per_cell: int = 1
    option_step_limit: int = 100
    stuck_slack: int = 10
    prune_margin: float | None = None
    snap_cells: int = 1
    failure_cost: float = 1000.0
    seed: int = 0
    threads: int | None = 1

    def __post_init__(self):
        _check_settings(self, ("samples_per_cell", "option_step_limit", "stuck_slack", "snap_cells"))

    def describe(self) -> dict:
        return {"name": "dp", **{k: v for k, v in self.__dict__.items() if k != "stats"}}

    def _keep(self, cell: torch.Tensor, key: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        """Indices of distinct keys, at most ``samples_per_cell`` random ones per cell."""
        _, first = _first_of_each(key)
        order = first[torch.randperm(len(first), generator=gen)]
        cell_sorted, perm = torch.sort(cell[order], stable=True)
        rank = torch.arange(len(order)) - torch.searchsorted(cell_sorted, cell_sorted, side="left")
        return order[perm[rank < self.samples_per_cell]]

    def _outcomes(self, ctx: _Context, local: torch.Tensor, key: torch.Tensor, n_goals: int) -> dict:
        """Outcomes of every option from each (snapped) state, simulated once per distinct key."""
        new = (~torch.isin(key, ctx.keys)).nonzero().flatten()
        if len(new):
            new = new[_first_of_each(key[new])[1]]
            start = ctx.frames.to_world(local[new], torch.zeros(len(new), dtype=torch.long))
            ctx.append(key[new], self._simulate(ctx, start, n_goals))
        return ctx.lookup(key)

    def _simulate(self, ctx: _Context, start: torch.Tensor, n_goals: int) -> dict:
        n = start.shape[0]
        s = start.repeat_interleave(n_goals, 0)
        tile = torch.zeros(n * n_goals, dtype=torch.long)
        goal = torch.arange(n_goals).repeat(n)
        # An option is expected to take V_g(s) steps (its true cost); on the track it can take longer only
        # when it lands past its exit outside the next tile and crashes there, again and again. Cut it off
        # after ``stuck_slack`` steps more than expected (and never later than the step limit).
        # Options more than ``prune_margin`` steps slower here than the fastest are not explored (they count as
        # failed from this sample): one would have to save that much downstream to be chosen.
        costs = ctx.executor.true_costs(start, tile[:n])
        expected = costs.reshape(-1)
        limit = (expected.ceil() + self.stuck_slack).clamp(max=self.option_step_limit)
        hopeless = expected >= self.option_step_limit
        if self.prune_margin is not None:
            hopeless |= (costs > costs.amin(1, keepdim=True) + self.prune_margin).reshape(-1)
        limit = torch.where(hopeless, 0, limit).long()
        end, end_tile, finished, failed, _ = run_options(ctx.sim, ctx.executor, s, tile, goal, limit)
        cell = ctx.executor.exit_cell(end, tile)
        going = ~finished & ~failed
        nxt = ctx.frames.to_local(end, end_tile.clamp(max=ctx.track.n_tiles - 1))
        # every option's true cost from each outcome, in the next tile's frame: (n * G, G)
        onward = torch.full((n * n_goals, n_goals), self.failure_cost)
        if bool(going.any()) and ctx.track.n_tiles > 1:
            onward[going] = ctx.executor.true_costs(end[going], end_tile[going])
        return {"finished": finished.view(n, n_goals), "failed": failed.view(n, n_goals),
                "cell": cell.view(n, n_goals), "next": nxt.view(n, n_goals, 4),
                "onward": onward.view(n, n_goals, n_goals)}

    def learn(self, track: Track, library: OptionLibrary, log=lambda *a: None) -> AbstractPolicy:
        threads = torch.get_num_threads()
        if self.threads is not None:
            torch.set_num_threads(self.threads)
        try:
            return self._learn(track, library, log)
        finally:
            torch.set_num_threads(threads)

    def _learn(self, track: Track, library: OptionLibrary, log) -> AbstractPolicy:
        gen = torch.Generator().manual_seed(self.seed)
        frames = TrackFrames(track)
        executor = OptionExecutor(library, frames)
        n_cells, n_goals, n_tiles = library.partition.n_cells, library.n_goals, track.n_tiles
        completion = torch.zeros(n_tiles, n_cells, n_goals, dtype=torch.float32)
        contexts: dict[str, _Context] = {}
        start_state, start_tile = TrackSim(track).start(1)
        local = frames.to_local(start_state, start_tile)
        cell = torch.zeros(1, dtype=torch.long)
        model = []
        for k in range(n_tiles):  # forward: a loop over tiles, batched over samples x options
            name = tile_context(track.tiles, k)
            ctx = contexts.get(name) or contexts.setdefault(name, _Context(name, library))
            local, key = snap(local, ctx.grid, self.snap_cells)
            out = self._outcomes(ctx, local, key, n_goals)
            model.append((cell, out))
            going = (~out["finished"] & ~out["failed"]).reshape(-1)
            if k + 1 == n_tiles or not bool(going.any()):
                break
            nxt_grid = library.sets["S" if track.tiles[k + 1] == "S" else "L"].grid
            nxt, nkey = snap(out["next"].reshape(-1, 4)[going], nxt_grid, self.snap_cells)
            ncell = out["cell"].reshape(-1)[going]
            keep = self._keep(ncell, nkey + ncell * nxt_grid.n_nodes, gen)
            local, cell = nxt[keep], ncell[keep]
            log("model_samples", len(keep), k)
        for k in reversed(range(len(model))):  # backward: exact on the sampled model
            cell_k, out = model[k]
            n = len(cell_k)
            if k + 1 < n_tiles:
                rows = completion[k + 1].index_select(0, out["cell"].reshape(-1)).view(n, n_goals, n_goals)
                target = (out["onward"] + rows).amin(-1)
            else:
                target = torch.zeros(n, n_goals)
            target = torch.where(out["finished"], 0.0, target)
            target = torch.where(out["failed"], self.failure_cost, target)
            sums = torch.zeros(n_cells, n_goals).index_add_(0, cell_k, target)
            counts = torch.zeros(n_cells).index_add_(0, cell_k, torch.ones(n))
            seen = counts > 0
            completion[k, seen] = sums[seen] / counts[seen, None]
            # a cell no sample reached: the worst of its tile's sampled cells (never optimistic)
            completion[k, ~seen] = completion[k, seen].amax(0)
        self.stats = {"model_tiles": len(model), "model_samples": sum(len(m[0]) for m in model),
                      "distinct_simulated": sum(len(c.keys) for c in contexts.values()),
                      "contexts": sorted(contexts)}
        return AbstractPolicy(completion, executor)


def _first_of_each(key: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Distinct keys and the index of the first occurrence of each."""
    unique, inverse = torch.unique(key, return_inverse=True)
    first = torch.full((len(unique),), len(key), dtype=torch.long).scatter_reduce_(
        0, inverse, torch.arange(len(key)), reduce="amin")
    return unique, first


__all__ = ["AbstractDP", "snap", "tile_context"]
