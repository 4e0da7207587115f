"""Relativised region options: one option set per tile type (straight, left turn), batched over goals.

A right turn reuses the left-turn set through the mirror homomorphism (``frames``). Executing option ``g``
on a track: map the car into its tile's option frame, act greedily on the interpolated action costs of ``g``
(never standing still), recode the action back (``i -> 2 - i`` in a right turn).

**What an option set holds.** A node's action costs are ``Q(n, a) = min(1 + U[row(n, a)], cap)``: the values ``U``
of its 9 successor states (``learners.value_iteration``), so value iteration's options store ``U`` (``G`` values a
node) instead of ``Q`` (``9 G``), and greedy execution reads the 9 successor values of each of a car's 4 corners:
the same numbers, bit for bit, that the action costs held. Only the nodes a legal state can interpolate from are
kept (a turn's live nodes). A learner that gives action costs only (Q-learning) keeps them (``ActionPolicy``).

**Airports** (``partition.Airports``): within ``band`` metres of the exit edge a fine option acts on its own
successor values, kept only for the nodes there; farther out it acts on those of its coarse option. A car counts
as near when all 4 of its corners are. The true costs ``v_true`` are the fine options' own, everywhere: the abstract
MDP reads them where the options start.

Tables are ``Table`` objects: loaded (read, checked and decompressed by ``ta_torch.store``) the first time they are
used, so a run holds only what it reads.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

import torch

from ta_torch import fused
from ta_torch.domain import GridSpacing, OptionDomain, live_nodes, progress
from ta_torch.frames import TrackFrames, recode_action
from ta_torch.grid import Corners, PlanarLocator, UniformGrid
from ta_torch.learners.actions import DEFAULT_CAP, greedy
from ta_torch.learners.result import Logger, no_log
from ta_torch.learners.value_iteration import goal_free_values
from ta_torch.learners.vi_sweep import BANNED, FixedActions, successor_rows
from ta_torch.partition import Airports, Partition, PseudoReward
from ta_torch.sim import N_ACTIONS, SPEED_STEP, STRAIGHT_ON, StepResult, TrackSim
from ta_torch.threads import map_workers, single_threaded_ops
from ta_torch.track import exit_frame

TILE_KINDS = ("S", "L")  # the two option sets; "R" tiles use "L" mirrored
CAP = DEFAULT_CAP


class Table:
    """Values at some nodes of a grid: ``(R, *F)`` float32 rows, a row per stored node, loaded on first use.

    Attributes:
        nodes: ``(R,)`` long, the grid node of each row (ascending).
        shape: ``(R, *F)`` of the values.
    """

    def __init__(self, nodes: torch.Tensor, values: torch.Tensor | Callable[[torch.Tensor], None],
                 features: tuple[int, ...]):
        """``values``: the ``(R, *F)`` tensor, or a function that fills a given ``(R, *F)`` float32 tensor (a file's)."""
        self.nodes = nodes
        self.shape = (len(nodes), *features)
        self._values = values if isinstance(values, torch.Tensor) else None
        self._load = None if isinstance(values, torch.Tensor) else values
        self._padded: torch.Tensor | None = None

    @property
    def loaded(self) -> bool:
        return self._padded is not None or self._values is not None

    @property
    def values(self) -> torch.Tensor:
        """``(R, *F)``."""
        return self.padded[:-1]

    @property
    def padded(self) -> torch.Tensor:
        """``(R + 1, *F)``: the values and a last row of ``CAP``, which nodes the table does not hold read."""
        if self._padded is None:
            self.place(torch.empty(self.shape[0] + 1, *self.shape[1:]))
        return self._padded

    def place(self, out: torch.Tensor) -> None:
        """Hold the padded values in ``out``, an ``(R + 1, *F)`` float32 tensor (a slice of a buffer shared with other
        tables, ``MergedTables``): read into it where not read yet, else copied there."""
        if self._padded is not None:
            out.copy_(self._padded)
        elif self._values is not None:
            out[:-1] = self._values
        else:
            self._load(out[:-1])
        out[-1] = CAP
        self._padded, self._values, self._load = out, None, None

    def row_of(self, n_nodes: int) -> torch.Tensor:
        """``(n_nodes,)`` long: every node's row, ``R`` (the cap row) for nodes the table does not hold."""
        out = torch.full((n_nodes,), self.shape[0], dtype=torch.long)
        out[self.nodes] = torch.arange(self.shape[0])
        return out


def successor_action_rows(grid: UniformGrid, table: Table, out: torch.Tensor | None = None,
                          offset: int = 0) -> torch.Tensor:
    """``(M, 9)`` long: per node of ``grid`` and action, the row of its successor in ``table`` plus ``offset``; the cap
    row (``R``, plus ``offset``) for actions a stopped car may not take, for successors and nodes the table does not
    hold. Written into ``out`` (an ``(M, 9)`` long tensor) if given. Only the held nodes' successors are computed:
    the others read the cap row whatever their successors."""
    n_rows = table.shape[0]
    rows = table.row_of(grid.n_nodes + 1)  # the banned successor (node M) and nodes not held: row R
    if offset:
        rows += offset
    succ = successor_rows(table.nodes, grid.size[2], grid.size[3], banned=grid.n_nodes)  # (R, 9)
    out = torch.empty(grid.n_nodes, N_ACTIONS, dtype=torch.long) if out is None else out
    out.fill_(n_rows + offset)
    out.index_copy_(0, table.nodes, rows.index_select(0, succ.view(-1)).view(-1, N_ACTIONS))
    return out


class _SuccessorTable:
    """Greedy action costs from successor values ``U (R, G)``: per node and action, the flat index of its successor's
    row in ``U`` (``row * G``; the cap row for actions a stopped car may not take and for nodes the table does not
    hold: ``successor_action_rows``). An action's cost is ``min(1 + U, cap)``: the number the action costs held."""

    def __init__(self, grid: UniformGrid, table: Table):
        self.table = table
        self.action_index = flat_action_index(successor_action_rows(grid, table), table.shape[0] + 1, table.shape[1])

    def costs(self, corners, goal: torch.Tensor) -> torch.Tensor:
        """``(N, 9)`` interpolated action costs of cars with corners ``(N, C)`` following goals ``goal (N,)``."""
        return successor_costs(self.table.padded, self.action_index, corners, goal)


def flat_action_index(rows: torch.Tensor, n_rows: int, n_goals: int) -> torch.Tensor:
    """``(M, 9)``: successor rows ``rows (M, 9)`` of a table ``(n_rows, n_goals)`` as flat positions of each row's
    first value (``row * G``), in int32 where every flat position fits (half the bytes the executor gathers for
    every car at every step), else int64."""
    dtype = torch.int32 if n_rows * n_goals <= torch.iinfo(torch.int32).max else torch.long
    return (rows * n_goals).to(dtype)


def successor_costs(values: torch.Tensor, action_index: torch.Tensor, corners, goal: torch.Tensor) -> torch.Tensor:
    """``(N, 9)`` interpolated action costs ``min(1 + U, cap)`` of cars with corners ``(N, C)`` following goals
    ``goal (N,)``: ``action_index (M, 9)`` is every node's successors' flat positions in ``values (R, G)``
    (``flat_action_index``)."""
    n, c = corners.index.shape
    index = action_index.index_select(0, corners.index.reshape(-1)).view(n, c, N_ACTIONS)
    index.add_(goal.to(index.dtype).view(n, 1, 1))  # the goal is below G
    q = values.view(-1).index_select(0, index.view(-1)).view(n, c, N_ACTIONS).add_(1.0).clamp_(max=CAP)
    return q.mul_(corners.weight.to(q.dtype).view(n, c, 1)).sum(1)


def interpolate_rows(rows: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """``(N, G)`` from each state's corner rows ``rows (N * C, G)`` and weights ``weight (N, C)``: the weighted rows
    summed corner by corner in order, each product rounded, then each sum (no fused multiply-add: the same numbers
    on every machine and in ``ta_torch.fused``; a batched matrix product chooses its kernel by size)."""
    n, c = weight.shape
    g = rows.shape[1]  # explicit: an empty batch has no size to infer
    parts, w = rows.view(n, c, g), weight.to(rows.dtype)
    out = parts[:, 0] * w[:, :1]
    for k in range(1, c):  # a loop over corners
        out += parts[:, k] * w[:, k:k + 1]
    return out


class SuccessorPolicy:
    """Options acting on successor values (value iteration's flat library)."""

    form = "successor"

    def __init__(self, grid: UniformGrid, succ: Table):
        self.grid, self.succ = grid, succ
        self._tables: _SuccessorTable | None = None

    def tables(self) -> dict[str, Table]:
        return {"succ": self.succ}

    def costs(self, corners, goal: torch.Tensor) -> torch.Tensor:
        if self._tables is None:
            self._tables = _SuccessorTable(self.grid, self.succ)
        return self._tables.costs(corners, goal)


class AirportsPolicy:
    """Fine options near the exit, their coarse options farther out (see the module docstring).

    Attributes:
        fine: ``(R_band, G)`` successor values of the fine options at the nodes within the band.
        coarse: ``(R, G_c)`` successor values of the coarse options.
        parent: ``(G,)`` long, the coarse option each fine option follows far from the exit.
    """

    form = "airports"

    def __init__(self, grid: UniformGrid, fine: Table, coarse: Table, parent: torch.Tensor):
        self.grid, self.fine, self.coarse, self.parent = grid, fine, coarse, parent
        self._near = torch.zeros(grid.n_nodes, dtype=torch.bool)
        self._near[fine.nodes] = True
        self._tables: tuple[_SuccessorTable, _SuccessorTable] | None = None

    def tables(self) -> dict[str, Table]:
        return {"fine": self.fine, "coarse": self.coarse}

    def near(self, corners) -> torch.Tensor:
        """``(N,)``: the cars whose corners all lie within the band."""
        return self._near[corners.index].all(1)

    def costs(self, corners, goal: torch.Tensor) -> torch.Tensor:
        if self._tables is None:
            self._tables = (_SuccessorTable(self.grid, self.fine), _SuccessorTable(self.grid, self.coarse))
        fine, coarse = self._tables
        near = self.near(corners)
        n_near = int(near.sum())
        if n_near == len(goal):
            return fine.costs(corners, goal)
        if n_near == 0:
            return coarse.costs(corners, self.parent.index_select(0, goal))
        out = torch.empty(len(goal), N_ACTIONS)
        for flag, table, goals in ((True, fine, goal), (False, coarse, self.parent.index_select(0, goal))):
            idx = (near == flag).nonzero().flatten()
            part = type(corners)(corners.index.index_select(0, idx), corners.weight.index_select(0, idx))
            out[idx] = table.costs(part, goals.index_select(0, idx))
        return out


class ActionPolicy:
    """Options acting on stored action costs ``q (R, G, A)`` (learners that give no successor values)."""

    form = "action"

    def __init__(self, grid: UniformGrid, q: Table):
        self.grid, self.q = grid, q
        self._rows: torch.Tensor | None = None

    def tables(self) -> dict[str, Table]:
        return {"q": self.q}

    def costs(self, corners, goal: torch.Tensor) -> torch.Tensor:
        if self._rows is None:
            self._rows = self.q.row_of(self.grid.n_nodes)
        n, c = corners.index.shape
        values = self.q.padded
        g = values.shape[1]
        rows = self._rows.index_select(0, corners.index.reshape(-1)).view(n, c)
        q = values.view(-1, N_ACTIONS).index_select(0, (rows * g + goal.view(n, 1)).view(-1)).view(n, c, N_ACTIONS)
        return q.mul_(corners.weight.to(q.dtype).view(n, c, 1)).sum(1)  # q: a fresh gather


Policy = SuccessorPolicy | AirportsPolicy | ActionPolicy


@dataclass
class OptionSet:
    """The G options of one tile type.

    Attributes:
        kind: "S" or "L".
        grid: the tile type's value grid.
        policy: what greedy execution reads (``SuccessorPolicy``, ``AirportsPolicy`` or ``ActionPolicy``).
        v_true: ``(R, G)`` true cost (expected steps to terminate) of each option's greedy policy at the stored nodes.
    """

    kind: str
    grid: UniformGrid
    policy: Policy
    v_true: Table
    _true_rows: torch.Tensor | None = field(default=None, repr=False)

    @classmethod
    def from_q(cls, kind: str, q: torch.Tensor, v_true: torch.Tensor, grid: UniformGrid) -> OptionSet:
        """An option set of action costs ``q (G, M, A)`` and true costs ``v_true (G, M)`` at every node."""
        nodes = torch.arange(grid.n_nodes)
        return cls(kind, grid, ActionPolicy(grid, Table(nodes, q.permute(1, 0, 2), q.shape[::2])),
                   Table(nodes, v_true.t(), (v_true.shape[0],)))

    @property
    def n_goals(self) -> int:
        return self.v_true.shape[1]

    def tables(self) -> dict[str, Table]:
        """Every table of the set by name (``v_true`` and the policy's)."""
        return {**self.policy.tables(), "v_true": self.v_true}

    def greedy_actions(self, local: torch.Tensor, goal: torch.Tensor,
                       crash_ahead: torch.Tensor | None = None) -> torch.Tensor:
        """Option-frame actions ``(N,)`` of cars at option-frame states ``(N, 4)`` following options ``goal (N,)``:
        greedy on the interpolated action costs, never staying stopped (``learners.base.greedy``)."""
        return greedy(self.policy.costs(self.grid.locate(local), goal), local[:, 3], crash_ahead)

    def true_costs_all_goals(self, local: torch.Tensor) -> torch.Tensor:
        """``(N, G)`` every option's true cost at option-frame states ``(N, 4)``: one ``(C, G)`` gather and a
        batched ``(1, C) @ (C, G)`` product per state (the same values as ``grid.interpolate`` on ``v_true``)."""
        corners = self.grid.locate(local)
        return interpolate_rows(self.true_costs_at_nodes(corners.index.reshape(-1)), corners.weight)

    def true_costs_of(self, corners, goal: torch.Tensor) -> torch.Tensor:
        """``(N,)`` the true cost of option ``goal[i]`` at the state with corners ``corners`` ``(N, C)`` (``grid.locate``
        of option-frame states): ``true_costs_all_goals`` of that option alone, up to float rounding."""
        n, c = corners.index.shape
        rows = self._rows().index_select(0, corners.index.reshape(-1)).view(n, c)
        values = self.v_true.padded.view(-1).index_select(0, (rows * self.n_goals + goal[:, None]).view(-1)).view(n, c)
        return (values * corners.weight.to(values.dtype)).sum(1)

    def true_costs_at_nodes(self, node: torch.Tensor) -> torch.Tensor:
        """``(N, G)`` every option's true cost at grid nodes ``node (N,)``: the stored values (the cap at nodes the set
        does not hold)."""
        return self.v_true.padded.index_select(0, self._rows().index_select(0, node))

    def _rows(self) -> torch.Tensor:
        """``(M,)`` long: every grid node's row of ``v_true.padded`` (made once)."""
        if self._true_rows is None:
            self._true_rows = self.v_true.row_of(self.grid.n_nodes)
        return self._true_rows


@dataclass
class OptionLibrary:
    """Both option sets and what defines them (checked against every run that loads them).

    ``fingerprint``: set when the library was read from or written to a file (``option_model.library_fingerprint``
    then needs no tensor).
    """

    spacing: GridSpacing
    partition: Partition
    pseudo: PseudoReward
    learner: dict
    sets: dict[str, OptionSet]
    stats: dict = field(default_factory=dict)
    fingerprint: str | None = None
    _merged: MergedTables | None = field(default=None, repr=False, compare=False)

    def merged(self) -> MergedTables:
        """Both sets' tables in one numbering (``MergedTables``; requires ``MergedTables.supports``), kept."""
        if self._merged is None:
            self._merged = MergedTables(self.sets)
        return self._merged

    @property
    def n_goals(self) -> int:
        return self.partition.n_cells

    def read(self, kinds=TILE_KINDS, names: tuple[str, ...] | None = None) -> None:
        """Read (and check and decompress) now the tables of the option sets of ``kinds`` not read yet: all of them,
        or those ``names`` (``"v_true"``: the true costs alone); with both sets' successor values, their merged
        successor rows too (``MergedTables.action_index``: an index of the library's, not of a track)."""
        if all(k in kinds for k in TILE_KINDS) and MergedTables.supports(self.sets):
            for name in ("succ", "v_true"):  # both sets' tables read into one buffer each (no copy later)
                if names is None or name in names:
                    self.merged().part(name)
            if names is None or "succ" in names:  # and the successor rows of every node, which running options reads
                self.merged().action_index  # noqa: B018 - building it is the point
        for kind in kinds:
            for name, table in self.sets[kind].tables().items():
                if names is None or name in names:
                    table.padded  # noqa: B018 - reading it is the point


def track_kinds(tiles: str) -> tuple[str, ...]:
    """The option sets a track's tiles use."""
    return tuple(kind for kind in TILE_KINDS if any((tile == "S") == (kind == "S") for tile in tiles))


def band_positions(grid: UniformGrid, is_turn: bool, band: float) -> torch.Tensor:
    """``(M,)`` bool: the nodes at positions within ``band`` metres of the exit edge, measured along the tile (x for a
    straight; for a turn the arc at the middle radius, 1.5 m, from the node's angle to the exit)."""
    nodes = grid.node_coords()
    along = progress(nodes, is_turn)
    to_exit = 1.0 - along if not is_turn else (torch.pi / 2 - along) * 1.5
    return to_exit <= band + 1e-9


def coarse_actions(grid: UniformGrid, succ: torch.Tensor, live: torch.Tensor, chunk: int = 8192) -> torch.Tensor:
    """``(M, G_c)`` uint8: the greedy action of each coarse option at every node, the way execution picks it at a node
    (``learners.base.greedy`` on its action costs, never staying stopped)."""
    m, g = succ.shape
    rows = successor_rows(torch.arange(m), grid.size[2], grid.size[3], banned=m)
    ext = torch.cat([succ, torch.full((1, g), BANNED)])
    speed = grid.node_coords()[:, 3]
    out = torch.zeros(m, g, dtype=torch.uint8)
    for start in range(0, m, chunk):  # a loop over chunks of nodes (memory), batched within
        r = rows[start:start + chunk]
        q = ext.index_select(0, r.reshape(-1)).add_(1.0).clamp_(max=CAP).view(len(r), N_ACTIONS, g).permute(0, 2, 1)
        out[start:start + chunk] = greedy(q.reshape(-1, N_ACTIONS), speed[start:start + chunk].repeat_interleave(g)
                                          ).view(len(r), g).to(torch.uint8)
    return out


def _learn_airports(domain: OptionDomain, partition: Airports, pseudo: PseudoReward, learner, log, checkpoint):
    """An airports option set (see the module docstring): the coarse options by value iteration over the whole
    tile, then the fine options over the band, following their coarse options beyond it (their values there are
    those of the coarse option's actions, so the fine options' values and true costs are those of the policy they
    run)."""
    from ta_torch.learners.value_iteration import value_iteration

    if not hasattr(learner, "sweep_args"):
        from ta_torch.errors import ConfigError

        raise ConfigError("partition: the airports hierarchy is learned by value iteration; use "
                          "low_level=value_iteration")
    grid, turn = domain.grid, domain.is_turn
    args = learner.sweep_args()
    warm = goal_free_values(domain, **args)
    coarse_domain = OptionDomain(turn, domain.spacing, partition.coarse(), pseudo)
    coarse = value_iteration(coarse_domain, true_values=True, **args,
                             log=lambda tag, v, s: log(f"coarse/{tag}", v, s), checkpoint=checkpoint.child("coarse"),
                             warm=warm)
    near = band_positions(grid, turn, partition.band)
    hs = grid.size[2] * grid.size[3]
    far_positions = ~near.view(-1, hs)[:, 0]
    action = coarse_actions(grid, coarse.successor, domain.live)[:, partition.parents()]
    fine = value_iteration(domain, true_values=True, **args, log=log,
                           checkpoint=checkpoint.child("fine"), fixed=FixedActions(far_positions, action), warm=warm)
    live = domain.live
    band_nodes = live[near[live]]
    policy = AirportsPolicy(grid, Table(band_nodes, fine.successor[band_nodes], (domain.n_goals,)),
                            Table(live, coarse.successor[live], (coarse_domain.n_goals,)), partition.parents())
    stats = {"coarse": coarse.stats, **fine.stats, "band_nodes": len(band_nodes)}
    return policy, fine.v_true, stats


def random_library(spacing: GridSpacing, partition: Partition, generator: torch.Generator,
                   pseudo: PseudoReward | None = None, scale: float = 50.0) -> OptionLibrary:
    """A library of uniformly random successor values and true costs in ``[0, scale)`` steps at the live nodes, in
    value iteration's form and of the shapes ``spacing`` and ``partition`` give: for plumbing, tests and throughput
    benchmarks (its options wander), never for results."""
    sets = {}
    g = partition.n_cells
    for kind in TILE_KINDS:
        grid = spacing.tile_grid(kind == "L")
        live = live_nodes(grid, kind == "L")
        succ = Table(live, torch.rand(len(live), g, generator=generator) * scale, (g,))
        true = Table(live, torch.rand(len(live), g, generator=generator) * scale, (g,))
        sets[kind] = OptionSet(kind, grid, SuccessorPolicy(grid, succ), true)
    return OptionLibrary(spacing, partition, pseudo or PseudoReward(), {"name": "random"}, sets)


def learn_library(spacing: GridSpacing, partition: Partition, pseudo: PseudoReward, learner,
                  log: Logger = no_log, checkpoint=None, workers: int = 1) -> OptionLibrary:
    """Learn the straight and left-turn option sets with a low-level learner (``learner.learn``).

    Value iteration's sets keep successor values (``SuccessorPolicy``), other learners' their action costs
    (``ActionPolicy``); an ``Airports`` partition gives an airports set (``AirportsPolicy``), by value iteration.
    ``checkpoint`` (a ``checkpoint.Checkpoint``): each option set checkpoints beside it and a killed run resumes.
    ``workers`` > 1 learns the two sets side by side (each on one thread: ``learners.base.single_threaded_ops``);
    their CPU seconds are each thread's own, so ``stats["cpu_s"]`` is the same either way.
    """
    from ta_torch.checkpoint import Checkpoint

    checkpoint = checkpoint or Checkpoint(None)

    def learn_kind(kind: str) -> tuple[OptionSet, dict]:
        domain = OptionDomain(kind == "L", spacing, partition, pseudo)
        cpu0, wall0 = time.thread_time(), time.perf_counter()
        kind_log = lambda tag, v, s: log(f"options_{kind}/{tag}", v, s)
        if isinstance(partition, Airports):
            policy, v_true, learned = _learn_airports(domain, partition, pseudo, learner, kind_log,
                                                      checkpoint.child(kind))
        else:
            result = learner.learn(domain, true_values=True, log=kind_log, checkpoint=checkpoint.child(kind))
            v_true, learned = result.v_true, result.stats
            live = domain.live
            if result.successor is not None:
                policy = SuccessorPolicy(domain.grid, Table(live, result.successor[live], (domain.n_goals,)))
            else:
                policy = ActionPolicy(domain.grid, Table(live, result.q[:, live].permute(1, 0, 2),
                                                         (domain.n_goals, N_ACTIONS)))
        true = Table(domain.live, v_true[:, domain.live].t(), (domain.n_goals,))
        stats = {"cpu_s": time.thread_time() - cpu0, "wall_s": time.perf_counter() - wall0, **learned}
        return OptionSet(kind, domain.grid, policy, true), stats

    wall0 = time.perf_counter()
    with single_threaded_ops():
        learned = map_workers(learn_kind, TILE_KINDS, workers)
    sets = {kind: opts for kind, (opts, _) in zip(TILE_KINDS, learned)}
    stats = {kind: st for kind, (_, st) in zip(TILE_KINDS, learned)}
    stats["cpu_s"] = sum(stats[k]["cpu_s"] for k in TILE_KINDS)
    stats["wall_s"] = time.perf_counter() - wall0
    stats["workers"] = workers
    return OptionLibrary(spacing, partition, pseudo, learner.describe(), sets, stats)


class MergedTables:
    """Both option sets of a library in one numbering, so that a batch of cars on straights and turns reads each
    table in one gather (``OptionExecutor``): the nodes of "S" then those of "L" (``node_offset``), and the rows of
    each set's padded table (its cap row included) likewise, in one buffer that the sets' ``Table`` objects hold
    too (no copy where placed before they are read, ``OptionLibrary.read``). The same numbers and the same
    arithmetic as each set's own tables, bit for bit; only where both sets act on successor values over grids that
    differ in size alone (``supports``).

    Attributes:
        size: ``(2, d)`` long grid sizes of "S" and "L"; node_offset: ``(2,)`` long.
    """

    def __init__(self, sets: dict[str, OptionSet]):
        self.sets = sets
        straight, turn = sets["S"], sets["L"]
        self.grid = straight.grid
        self.size = torch.tensor([straight.grid.size, turn.grid.size])
        self.node_offset = torch.tensor([0, straight.grid.n_nodes])
        g = self.grid  # the tile grids' pattern: (x, y) interpolated, heading and velocity exact
        self._locator = PlanarLocator(g.low, g.spacing, self.size, g.periodic, g.exact)
        self.n_goals = straight.n_goals
        self._parts: dict[str, torch.Tensor] = {}
        self._action_index: torch.Tensor | None = None
        self._true_rows: torch.Tensor | None = None

    @staticmethod
    def supports(sets: dict[str, OptionSet]) -> bool:
        """Whether both sets act on successor values over grids that differ in size alone, with as many goals,
        of the pattern ``grid.PlanarLocator`` locates in (every tile grid this project makes)."""
        if not all(k in sets for k in TILE_KINDS):
            return False
        straight, turn = sets["S"], sets["L"]
        a, b = straight.grid, turn.grid
        return (isinstance(straight.policy, SuccessorPolicy) and isinstance(turn.policy, SuccessorPolicy)
                and straight.n_goals == turn.n_goals
                and (a.low, a.spacing, a.periodic, a.exact) == (b.low, b.spacing, b.periodic, b.exact)
                and PlanarLocator.supports(torch.tensor([a.size, b.size]), a.periodic, a.exact))

    def part(self, name: str) -> torch.Tensor:
        """``(R_S + 1 + R_L + 1, G)``: table ``name`` ("succ" or "v_true") of both sets, back to back, placed in one
        buffer on first use (``Table.place``)."""
        if name not in self._parts:
            tables = [self.sets[k].tables()[name] for k in TILE_KINDS]
            out = torch.empty(sum(t.shape[0] + 1 for t in tables), *tables[0].shape[1:])
            start = 0
            for t in tables:  # a loop over the two tile types
                t.place(out[start:start + t.shape[0] + 1])
                start += t.shape[0] + 1
            self._parts[name] = out
        return self._parts[name]

    @property
    def action_index(self) -> torch.Tensor:
        """``(M_S + M_L, 9)``: the flat position of the successor row of every node and action in the merged
        successor values (``_SuccessorTable``, ``flat_action_index``)."""
        if self._action_index is None:
            straight, turn = self.sets["S"], self.sets["L"]
            m, r = straight.grid.n_nodes, straight.policy.succ.shape[0] + 1
            rows = torch.empty(m + turn.grid.n_nodes, N_ACTIONS, dtype=torch.long)
            successor_action_rows(straight.grid, straight.policy.succ, rows[:m])
            successor_action_rows(turn.grid, turn.policy.succ, rows[m:], offset=r)
            self._action_index = flat_action_index(rows, r + turn.policy.succ.shape[0] + 1, self.n_goals)
        return self._action_index

    @property
    def true_rows(self) -> torch.Tensor:
        """``(M_S + M_L,)`` long: the row of every node in the merged true costs."""
        if self._true_rows is None:
            straight, turn = self.sets["S"], self.sets["L"]
            self._true_rows = torch.cat([straight.v_true.row_of(straight.grid.n_nodes),
                                         turn.v_true.row_of(turn.grid.n_nodes) + straight.v_true.shape[0] + 1])
        return self._true_rows

    def locate(self, local: torch.Tensor, turn: torch.Tensor) -> Corners:
        """Corners ``(N, C)`` in the merged node numbering of option-frame states ``(N, 4)`` on tiles of type
        ``turn (N,)`` (long, 1 for "L")."""
        corners = self._locator(local, turn)
        return Corners(corners.index.add_(self.node_offset.index_select(0, turn)[:, None]), corners.weight)

    def action_costs(self, corners: Corners, goal: torch.Tensor) -> torch.Tensor:
        """``(N, 9)`` interpolated action costs of goals ``goal (N,)`` (``_SuccessorTable.costs``)."""
        return successor_costs(self.part("succ"), self.action_index, corners, goal)

    def true_costs(self, corners: Corners) -> torch.Tensor:
        """``(N, G)`` every option's true cost (``OptionSet.true_costs_all_goals``)."""
        rows = self.part("v_true").index_select(0, self.true_rows.index_select(0, corners.index.reshape(-1)))
        return interpolate_rows(rows, corners.weight)


class OptionExecutor:
    """Runs options of a library on a track's tiles, batched over cars of mixed tile types."""

    def __init__(self, library: OptionLibrary, frames: TrackFrames):
        self.library = library
        self.frames = frames
        self.sim = TrackSim(frames.track)
        self.kind_of_tile = frames.is_turn(torch.arange(frames.track.n_tiles))  # True -> "L" set
        self._turn_code = self.kind_of_tile.long()
        both = bool(self.kind_of_tile.any()) and not bool(self.kind_of_tile.all())
        # a track of both tile types reads both sets' tables in one gather each (bit for bit the same numbers)
        self.merged = library.merged() if both and MergedTables.supports(library.sets) else None
        self._fused = fused.FusedStep(self) if self.merged is not None and fused.available() else None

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
            return self.merged.true_costs(self.merged.locate(local, self._turn_code.index_select(0, tile)))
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
        same with or without it). Fused into one compiled loop over cars where it can be (``ta_torch.fused``)."""
        if self._fused is not None:
            return self._fused(state, tile, goal)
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
            return self.merged.action_costs(self.merged.locate(local, self._turn_code.index_select(0, tile)), goal)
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
        out = executor.step(s, k, goal.index_select(0, idx))
        state[idx], tile[idx] = out.state, out.tile
        steps[idx] += 1
        finished[idx] = out.finished
        done = out.advanced | out.finished
        active[idx] = ~done
        keep = ~done & (steps[idx] < limit[idx])
        idx = idx[keep]
    return OptionRun(state, tile, finished, active, steps)


__all__ = [
    "TILE_KINDS",
    "ActionPolicy",
    "AirportsPolicy",
    "OptionExecutor",
    "OptionLibrary",
    "OptionSet",
    "SuccessorPolicy",
    "Table",
    "band_positions",
    "learn_library",
    "live_nodes",
    "run_options",
]
