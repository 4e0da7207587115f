"""Running options on a track: ``OptionExecutor`` (greedy actions of options on a track's tiles, batched over cars of
mixed tile types) and ``run_options`` (options run until their cars leave their tiles)."""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import torch

from ta_torch.frames import TrackFrames, recode_action
from ta_torch.fused import FusedStep
from ta_torch.fused import available as fused_available
from ta_torch.learners.actions import greedy
from ta_torch.merged import MergedTables
from ta_torch.options import OptionLibrary
from ta_torch.sim import N_ACTIONS, SPEED_STEP, STRAIGHT_ON, StepResult, TrackSim
from ta_torch.track import exit_frame


class OptionExecutor:
    """Runs options of a library on a track's tiles, batched over cars of mixed tile types.

    Attributes:
        kind_of_tile: ``(K,)`` bool, True on turns (the "L" set); turn_code: the same as long.
        merged: the library's ``merged.MergedTables`` on a track of both tile types (where they support it), else None.
        fused: the compiled path's step (numba, ``fused.FusedStep``) where merged tables and numba run it, else None.
    """

    def __init__(self, library: OptionLibrary, frames: TrackFrames):
        self.library = library
        self.frames = frames
        self.sim = TrackSim(frames.track)
        self.kind_of_tile = frames.is_turn(torch.arange(frames.track.n_tiles))  # True -> "L" set
        self.turn_code = self.kind_of_tile.long()
        both = bool(self.kind_of_tile.any()) and not bool(self.kind_of_tile.all())
        # a track of both tile types reads both sets' tables in one gather each (bit for bit the same numbers)
        self.merged = library.merged() if both and MergedTables.supports(library.sets) else None
        self.fused = FusedStep(self) if self.merged is not None and fused_available() else None

    def _by_kind(self, tile: torch.Tensor):
        """``(option set, index of its cars or None for all)`` for each tile type present."""
        turn = self.kind_of_tile.index_select(0, tile)
        n_turn = int(turn.sum())
        if n_turn in (0, len(tile)):  # one type only (the common case): no masking
            yield self.library.sets["L" if n_turn else "S"], None
            return
        for kind, flag in (("S", False), ("L", True)):  # a loop over the two tile types, not over cars
            yield self.library.sets[kind], (turn == flag).nonzero().flatten()

    def true_costs(self, state: torch.Tensor, tile: torch.Tensor) -> torch.Tensor:
        """``(N, G)`` true cost ``V_g(f_k(s))`` of every option at cars' states."""
        local = self.frames.to_local(state, tile)
        if self.merged is not None:
            return self.merged.true_costs(self.merged.locate(local, self.turn_code.index_select(0, tile)))
        out = torch.empty(state.shape[0], self.library.n_goals, dtype=torch.float32)
        for opts, idx in self._by_kind(tile):
            values = opts.true_costs_all_goals(local if idx is None else local.index_select(0, idx))
            if idx is None:
                out = values
            else:
                out[idx] = values
        return out

    def act(self, state: torch.Tensor, tile: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """Track actions ``(N,)`` of cars following option ``goal (N,)`` (in the option frame's numbering)."""
        local = self.frames.to_local(state, tile)
        crash_ahead = self.sim.crash_ahead(state, tile)  # on the track: past the exit it depends on the next tile
        costs = self.action_costs(local, tile, goal)
        return recode_action(greedy(costs, local[:, 3], crash_ahead), self.frames.mirror(tile))

    def step(self, state: torch.Tensor, tile: torch.Tensor, goal: torch.Tensor) -> StepResult:
        """``sim.step(state, tile, act(state, tile, goal))``, the same actions and results, with the stopped cars'
        look-ahead (``TrackSim.crash_ahead``) simulated only where it matters: each car acts as if speeding up
        straight on were safe, and the stopped cars that chose it and crashed choose again without it, from the
        same action costs, and step again (the look-ahead would have said exactly that; any other choice is the
        same with or without it). Fused into one numba-compiled loop over cars where it can be (``ta_torch.fused``)."""
        if self.fused is not None:
            return self.fused(state, tile, goal)
        local = self.frames.to_local(state, tile)
        costs, mirror = self.action_costs(local, tile, goal), self.frames.mirror(tile)
        action = recode_action(greedy(costs, local[:, 3]), mirror)
        out = self.sim.step(state, tile, action)
        redo = ((local[:, 3] < SPEED_STEP / 2) & (action == STRAIGHT_ON) & out.crashed).nonzero().flatten()
        if len(redo):  # distinct cars: plain index copies
            unsafe = torch.ones(len(redo), dtype=torch.bool)
            again = recode_action(greedy(costs.index_select(0, redo), local[:, 3].index_select(0, redo), unsafe),
                                  mirror.index_select(0, redo))
            fix = self.sim.step(state.index_select(0, redo), tile.index_select(0, redo), again)
            out = StepResult(*(field.index_copy(0, redo, part) for field, part in zip(out, fix)))
        return out

    def action_costs(self, local: torch.Tensor, tile: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """``(N, 9)`` interpolated option-frame action costs of cars at option-frame states ``local (N, 4)`` in
        tiles ``(N,)`` following options ``goal (N,)`` (``OptionSet.greedy_actions`` is greedy on them)."""
        if self.merged is not None:
            return self.merged.action_costs(self.merged.locate(local, self.turn_code.index_select(0, tile)), goal)
        out = None
        for opts, idx in self._by_kind(tile):
            if idx is None:
                return opts.policy.costs(opts.grid.locate(local), goal)
            part = opts.policy.costs(opts.grid.locate(local.index_select(0, idx)), goal.index_select(0, idx))
            out = part.new_empty(local.shape[0], N_ACTIONS) if out is None else out  # the tables' own dtype
            out[idx] = part  # distinct cars
        return out

    def exit_cell(self, state: torch.Tensor, left_tile: torch.Tensor) -> torch.Tensor:
        """Goal cell ``(N,)`` of cars that just left ``left_tile``, in that tile's option frame."""
        local = self.frames.to_local(state, left_tile)
        turn = self.kind_of_tile[left_tile]
        _, ey = exit_frame(local[:, 0], local[:, 1], turn)
        h_rel = local[:, 2] - torch.where(turn, torch.pi / 2, 0.0)
        return self.library.partition.cell(ey, h_rel, local[:, 3])


class OptionRun(NamedTuple):
    """Where N cars' options ended (``run_options``).

    Attributes:
        state, tile: ``(N, 4)`` end states and ``(N,)`` tiles (the next tile for an option that went on).
        finished: ``(N,)`` the car crossed the finish line.
        failed: ``(N,)`` the option was still running at its step limit (cut off).
        steps: ``(N,)`` steps the option took.
    """

    state: torch.Tensor
    tile: torch.Tensor
    finished: torch.Tensor
    failed: torch.Tensor
    steps: torch.Tensor


def run_options(executor: OptionExecutor, state: torch.Tensor, tile: torch.Tensor, goal: torch.Tensor,
                step_limit: torch.Tensor | int,
                before_step: Callable[[torch.Tensor, torch.Tensor, torch.Tensor], None] | None = None) -> OptionRun:
    """Run option ``goal (N,)`` of each car on the executor's track until it leaves its tile, finishes, or is cut
    off (a loop over time, batched over the cars still running).

    Args:
        step_limit: ``(N,)`` or one number: a car still in its option after this many steps is cut off
            (0: not run at all).
        before_step: called before each step as ``before_step(idx (M,), state (M, 4), tile (M,))`` with the cars
            still running (their indices into the batch, their states and tiles); it only observes.
    """
    n = state.shape[0]
    limit = torch.as_tensor(step_limit).expand(n)
    finished = torch.zeros(n, dtype=torch.bool)
    steps = torch.zeros(n, dtype=torch.long)
    state, tile = state.clone(), tile.clone()
    idx = (limit > 0).nonzero().flatten()
    active = limit > 0
    for _ in range(int(limit.max()) if n else 0):
        if len(idx) == 0:
            break
        s, k = state.index_select(0, idx), tile.index_select(0, idx)
        if before_step is not None:
            before_step(idx, s, k)
        out = executor.step(s, k, goal.index_select(0, idx))
        state[idx], tile[idx] = out.state, out.tile
        steps[idx] += 1
        finished[idx] = out.finished
        done = out.advanced | out.finished
        active[idx] = ~done
        keep = ~done & (steps[idx] < limit[idx])
        idx = idx[keep]
    return OptionRun(state, tile, finished, active, steps)


__all__ = ["OptionExecutor", "OptionRun", "run_options"]
