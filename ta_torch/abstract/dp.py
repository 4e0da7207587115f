"""The second abstract learner: dynamic programming on an abstract model estimated by running the options.

Forward, tile by tile from the start: every option's outcome is read from up to ``samples_per_cell`` entry
states of each goal cell reached so far (tile 0: the start state); the outcomes give the next tile's entry
states. Backward, from the finish: ``C(k, c, g)`` is the mean over the samples of cell ``c`` of
``V_g*(f_{k+1}(s')) + C(k + 1, c', g*)`` at each outcome ``(c', s')`` of ``g``, where ``g*`` minimises
``V_g'(n') + C(k + 1, c', g')`` at the grid node ``n'`` nearest ``f_{k+1}(s')``, the state the next tile's model
samples start from (0 past the finish, ``failure_cost`` when the option is cut off;
``ContextModel.best_onward``). A track only leads forward, so one backward pass solves the sampled model exactly
(the fixed point Algorithm 1 approaches by sampling).

Relativisation pays twice here. Model samples are snapped to the value grid's nodes, and an option's
outcome from a local entry state depends only on the tile's *context* (``option_model``). So the outcomes
are read from one table per context, shared by every tile of that context and, when the tables are built
once per library (``option_model.obtain_model``, the app's default), by every track. Without such tables
(``model=None``) each distinct (context, snapped entry state) is simulated when first reached, once per run.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch

from ta_torch.abstract.base import AbstractError, AbstractResult, check_settings, fill_unseen
from ta_torch.entry_values import solve_entry_values
from ta_torch.executor import OptionExecutor
from ta_torch.frames import TrackFrames
from ta_torch.learners.result import no_log
from ta_torch.model_keys import decode_state, first_of_each, snap
from ta_torch.option_model import (
    ContextModel,
    ModelSettings,
    OptionModelError,
    build_tables,
    going_on,
    tile_context,
    track_contexts,
)
from ta_torch.options import OptionLibrary
from ta_torch.policy import AbstractPolicy
from ta_torch.sim import start_states
from ta_torch.threads import torch_threads
from ta_torch.track import Track

VALUES = ("cell", "entry")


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
        precompute: the app builds every context's outcome table once per library and saves it beside the
            library (``option_model``); false: options are simulated from the states reached, in every run.
        values: ``"cell"``: the paper's completion ``C(k, c, g)``, one value per goal cell, on the sampled model;
            ``"entry"``: values at every entry node of the option model (``entry_values``: the lap's argmin reads
            the exit state of each option, not only its cell); needs ``precompute`` and ``snap_cells=1``.
    """

    samples_per_cell: int = 4
    option_step_limit: int = 100
    stuck_slack: int = 10
    prune_margin: float | None = None
    snap_cells: int = 1
    failure_cost: float = 1000.0
    seed: int = 0
    threads: int | None = 1
    precompute: bool = True
    values: str = "cell"

    def __post_init__(self):
        check_settings(self, ("samples_per_cell", "option_step_limit", "stuck_slack", "snap_cells"))
        margin = self.prune_margin
        if margin is not None and not (isinstance(margin, (int, float)) and 0 <= margin < float("inf")):
            raise AbstractError(f"abstract.prune_margin must be null or a finite number of steps >= 0; got {margin!r}")
        if not isinstance(self.precompute, bool):
            raise AbstractError(f"abstract.precompute must be true or false; got {self.precompute!r}")
        if self.values not in VALUES:
            raise AbstractError(f"abstract.values must be one of {', '.join(VALUES)}; got {self.values!r}")
        if self.values == "entry" and (not self.precompute or self.snap_cells != 1):
            raise AbstractError("abstract.values=entry reads the stored option model at every entry node: it needs "
                                f"abstract.precompute=true and abstract.snap_cells=1; got precompute={self.precompute}, "
                                f"snap_cells={self.snap_cells}")

    def describe(self) -> dict:
        return {"name": "dp", **asdict(self)}

    @property
    def outcome_settings(self) -> ModelSettings:
        """The settings an option's simulated outcome depends on (they name the stored tables)."""
        return ModelSettings(self.option_step_limit, self.stuck_slack, self.prune_margin, self.snap_cells)

    @property
    def model_settings(self) -> ModelSettings | None:
        """The stored option model this learner reads: ``outcome_settings``, or None without ``precompute``."""
        return self.outcome_settings if self.precompute else None

    def _keep(self, cell: torch.Tensor, key: torch.Tensor, gen: torch.Generator):
        """Indices of distinct keys, at most ``samples_per_cell`` random ones per cell; and the distinct keys and the
        index of each key's."""
        unique, first, inverse = first_of_each(key, inverse=True)
        order = first[torch.randperm(len(first), generator=gen)]
        cell_sorted, perm = torch.sort(cell[order], stable=True)
        rank = torch.arange(len(order)) - torch.searchsorted(cell_sorted, cell_sorted, side="left")
        return order[perm[rank < self.samples_per_cell]], (unique, inverse)

    def learn(self, track: Track, library: OptionLibrary, model: dict[str, ContextModel] | None = None,
              log=no_log) -> AbstractResult:
        """Solve the abstract MDP of ``track``; ``model``: outcome tables by context (``option_model``), used and
        extended in place; contexts missing from it are simulated as they are reached."""
        for name, table in (model or {}).items():
            if table.settings != self.outcome_settings:
                raise OptionModelError(f"option model {name} was built with {table.settings}, but abstract has "
                                       f"{self.outcome_settings}")
        with torch_threads(self.threads):
            if self.values == "entry":
                return self._learn_entry(track, library, dict(model or {}))
            return self._learn(track, library, log, dict(model or {}))

    def _learn_entry(self, track: Track, library: OptionLibrary, contexts: dict[str, ContextModel]) -> AbstractResult:
        missing = [name for name in track_contexts(track.tiles) if name not in contexts]
        if missing:  # tables the app did not hand over are built here, in memory (one shared run per tile type)
            contexts.update({c: t for c, (t, _) in build_tables(library, self.outcome_settings, missing).items()})
        values = solve_entry_values(track, contexts, self.failure_cost)
        stats = {"entry_rows": dict(sorted(values.n_rows.items())), "contexts": values.names}
        return AbstractResult(AbstractPolicy(None, OptionExecutor(library, TrackFrames(track)), values), stats)

    def _learn(self, track: Track, library: OptionLibrary, log, contexts: dict[str, ContextModel]) -> AbstractResult:
        gen = torch.Generator().manual_seed(self.seed)
        frames = TrackFrames(track)
        n_cells, n_goals, n_tiles = library.partition.n_cells, library.n_goals, track.n_tiles
        # tiles the forward pass never reaches keep the failure cost, never an optimistic 0 (SPEC section 4)
        completion = torch.full((n_tiles, n_cells, n_goals), self.failure_cost, dtype=torch.float32)
        start_state, start_tile = start_states(track, 1)
        local = frames.to_local(start_state, start_tile)
        cell = torch.zeros(1, dtype=torch.long)
        model, read, simulated = [], {}, 0
        for k in range(n_tiles):  # forward: a loop over tiles, batched over samples x options
            name = tile_context(track.tiles, k)
            ctx = contexts.get(name) or contexts.setdefault(name, ContextModel(name, library, self.outcome_settings))
            local, key = snap(local, ctx.grid, self.snap_cells)
            online = ctx.online
            out = ctx.lookup(local, key)
            simulated += ctx.online - online
            read.setdefault(name, []).append(key)
            going = going_on(out).reshape(-1)
            if k + 1 == n_tiles or not bool(going.any()):
                model.append((cell, out, ctx, None))
                break
            nxt_grid = library.sets["S" if track.tiles[k + 1] == "S" else "L"].grid
            ncell = out["cell"].reshape(-1)[going]
            if self.snap_cells == 1:  # the snapped end state is the stored nearest node: decode only the kept ones
                landings = ctx.landings(out)  # cell * nodes + node: the keys of the next tile's samples
                keep, landed = self._keep(ncell, landings, gen)
                local = decode_state(torch.remainder(landings[keep], nxt_grid.n_nodes), torch.zeros(len(keep), 2),
                                     nxt_grid)
            else:
                nxt, nkey = snap(ctx.next_states(out["pos"]).reshape(-1, 4)[going], nxt_grid, self.snap_cells)
                keep, _ = self._keep(ncell, nkey + ncell * nxt_grid.n_nodes, gen)
                local, landed = nxt[keep], None
            model.append((cell, out, ctx, landed))
            cell = ncell[keep]
            log("model_samples", len(keep), k)
        for k in reversed(range(len(model))):  # backward: exact on the sampled model
            cell_k, out, ctx, landed = model[k]
            n = len(cell_k)
            if k + 1 < n_tiles:
                target = ctx.best_onward(out, completion[k + 1], landed)  # (n, G)
            else:
                target = torch.zeros(n, n_goals)
            target = torch.where(out["finished"], 0.0, target)
            target = torch.where(out["failed"], self.failure_cost, target)
            # A skipped option (not run from a sample: its true cost there is at least the step limit) says
            # nothing about what follows it from the cell's other states: it is left out of the cell's mean.
            ran = (~out["skipped"]).float()
            sums = torch.zeros(n_cells, n_goals).index_add_(0, cell_k, torch.where(ran > 0, target, 0.0))
            counts = torch.zeros(n_cells, n_goals).index_add_(0, cell_k, ran)
            completion[k] = fill_unseen(sums / counts.clamp(min=1.0), counts > 0, self.failure_cost)
        stats = {"model_tiles": len(model), "model_samples": sum(len(m[0]) for m in model),
                 "distinct_entries": sum(len(torch.unique(torch.cat(keys))) for keys in read.values()),
                 "simulated": simulated, "contexts": sorted(read)}
        return AbstractResult(AbstractPolicy(completion, OptionExecutor(library, frames)), stats)
