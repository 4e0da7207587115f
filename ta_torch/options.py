"""Relativised region options: one option set per tile type (straight, left turn), batched over goals.

A right turn reuses the left-turn set through the mirror homomorphism (``frames``). Executing option ``g``
on a track: map the car into its tile's option frame, act greedily on the interpolated ``q[g]`` (never
standing still), recode the action back (``i -> 2 - i`` in a right turn).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from functools import cached_property
from typing import NamedTuple

import torch

from ta_torch.domain import GridSpacing, OptionDomain
from ta_torch.frames import TrackFrames, recode_action
from ta_torch.grid import UniformGrid, interpolate
from ta_torch.learners.base import Logger, greedy, no_log
from ta_torch.partition import Partition, PseudoReward
from ta_torch.sim import TrackSim
from ta_torch.track import exit_frame

TILE_KINDS = ("S", "L")  # the two option sets; "R" tiles use "L" mirrored


@dataclass
class OptionSet:
    """The G options of one tile type.

    Attributes:
        kind: "S" or "L".
        q: ``(G, M, A)`` float32 action costs (with pseudo-cost) at the nodes of ``grid``.
        v_true: ``(G, M)`` float32 true cost (expected steps to terminate) of each option's greedy policy.
        grid: the tile type's value grid.
    """

    kind: str
    q: torch.Tensor
    v_true: torch.Tensor
    grid: UniformGrid

    @cached_property
    def v_true_by_node(self) -> torch.Tensor:
        """``(M, G)``: ``v_true`` with each node's G values contiguous, for gathering every goal at few states."""
        return self.v_true.t().contiguous()

    def greedy_actions(self, local: torch.Tensor, goal: torch.Tensor,
                       crash_ahead: torch.Tensor | None = None) -> torch.Tensor:
        """Option-frame actions ``(N,)`` of cars at option-frame states ``(N, 4)`` following options ``goal (N,)``:
        greedy on the interpolated ``q[goal]``, never staying stopped (``learners.base.greedy``)."""
        return greedy(interpolate(self.q, self.grid.locate(local), goal), local[:, 3], crash_ahead)

    def true_costs_all_goals(self, local: torch.Tensor) -> torch.Tensor:
        """``(N, G)`` every option's true cost at option-frame states ``(N, 4)``: one ``(C, G)`` gather and a
        batched ``(1, C) @ (C, G)`` product per state (the same values as ``interpolate`` on ``v_true``)."""
        corners = self.grid.locate(local)
        n, c = corners.index.shape
        g = self.v_true.shape[0]
        rows = self.v_true_by_node.index_select(0, corners.index.reshape(-1)).view(n, c, g)
        return torch.bmm(corners.weight.to(rows.dtype).view(n, 1, c), rows).view(n, g)


@dataclass
class OptionLibrary:
    """Both option sets and what defines them (checked against every run that loads them)."""

    spacing: GridSpacing
    partition: Partition
    pseudo: PseudoReward
    learner: dict
    sets: dict[str, OptionSet]
    stats: dict = field(default_factory=dict)

    @property
    def n_goals(self) -> int:
        return self.partition.n_cells


def random_library(spacing: GridSpacing, partition: Partition, generator: torch.Generator,
                   pseudo: PseudoReward = PseudoReward()) -> OptionLibrary:
    """A library of uniformly random action costs and true costs in ``[0, 50)`` steps, of the shapes ``spacing`` and
    ``partition`` give: for plumbing, tests and throughput benchmarks (its options wander), never for results."""
    sets = {}
    for kind in TILE_KINDS:
        grid = spacing.tile_grid(kind == "L")
        q = torch.rand(partition.n_cells, grid.n_nodes, 9, generator=generator) * 50
        sets[kind] = OptionSet(kind, q, torch.rand(partition.n_cells, grid.n_nodes, generator=generator) * 50, grid)
    return OptionLibrary(spacing, partition, pseudo, {"name": "random"}, sets)


def learn_library(spacing: GridSpacing, partition: Partition, pseudo: PseudoReward, learner,
                  log: Logger = no_log, checkpoint=None) -> OptionLibrary:
    """Learn the straight and left-turn option sets with a low-level learner (``learner.learn``).

    ``checkpoint`` (a ``checkpoint.Checkpoint``): each option set checkpoints beside it and a killed run resumes.
    """
    from ta_torch.checkpoint import Checkpoint

    checkpoint = checkpoint or Checkpoint(None)
    sets, stats = {}, {}
    for kind in TILE_KINDS:
        domain = OptionDomain(kind == "L", spacing, partition, pseudo)
        cpu0, wall0 = time.process_time(), time.perf_counter()
        result = learner.learn(domain, true_values=True, log=lambda tag, v, s, k=kind: log(f"options_{k}/{tag}", v, s),
                               checkpoint=checkpoint.child(kind))
        stats[kind] = {"cpu_s": time.process_time() - cpu0, "wall_s": time.perf_counter() - wall0, **result.stats}
        sets[kind] = OptionSet(kind, result.q, result.v_true, domain.grid)
    stats["cpu_s"] = sum(stats[k]["cpu_s"] for k in TILE_KINDS)
    stats["wall_s"] = sum(stats[k]["wall_s"] for k in TILE_KINDS)
    return OptionLibrary(spacing, partition, pseudo, learner.describe(), sets, stats)


class OptionExecutor:
    """Runs options of a library on a track's tiles, batched over cars of mixed tile types."""

    def __init__(self, library: OptionLibrary, frames: TrackFrames):
        self.library = library
        self.frames = frames
        self.sim = TrackSim(frames.track)
        self.kind_of_tile = frames.is_turn(torch.arange(frames.track.n_tiles))  # True -> "L" set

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
        action = torch.empty(state.shape[0], dtype=torch.long)
        crash_ahead = self.sim.crash_ahead(state, tile)  # on the track: past the exit it depends on the next tile
        for opts, idx in self._by_kind(tile):
            part = local if idx is None else local.index_select(0, idx)
            g = goal if idx is None else goal.index_select(0, idx)
            crash = crash_ahead if crash_ahead is None or idx is None else crash_ahead.index_select(0, idx)
            chosen = opts.greedy_actions(part, g, crash)
            if idx is None:
                action = chosen
            else:
                action[idx] = chosen
        return recode_action(action, self.frames.mirror(tile))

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
                step_limit: torch.Tensor | int) -> OptionRun:
    """Run option ``goal (N,)`` of each car on the executor's track until it leaves its tile, finishes, or is cut
    off (a loop over time, batched over the cars still running).

    Args:
        step_limit: ``(N,)`` or one number: a car still in its option after this many steps is cut off
            (0: not run at all).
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
        out = executor.sim.step(s, k, executor.act(s, k, goal.index_select(0, idx)))
        state[idx], tile[idx] = out.state, out.tile
        steps[idx] += 1
        finished[idx] = out.finished
        done = out.advanced | out.finished
        active[idx] = ~done
        keep = ~done & (steps[idx] < limit[idx])
        idx = idx[keep]
    return OptionRun(state, tile, finished, active, steps)
