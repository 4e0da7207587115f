"""The hierarchical policy over (tile, entry goal cell) and its greedy controller (SPEC section 5).

Glossary:
    k, c   := abstract state: the tile a car is in and the goal cell it entered through (tile 0: cell 0)
    g      := abstract action: option g of tile k's type
    V_g(s) := option g's true cost (steps to terminate) at the car's entry state s, interpolated
    C      := completion values ``(K, n_cells, G)``: expected cost to the finish after option g completes

A car entering tile k picks ``argmin_g V_g(f_k(s)) + C(k, c, g)`` (``AbstractPolicy.scores``); the abstract
learners (``ta_torch.abstract``) estimate ``C``, the controller drives with it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import NamedTuple

import torch

from ta_torch.entry_values import EntryValues
from ta_torch.errors import ConfigError, check_positive_int
from ta_torch.executor import OptionExecutor, run_options


@dataclass
class AbstractPolicy:
    """The abstract values of a track and the executor of the options they choose among: completion values
    ``C (K, n_cells, G)`` (the paper's), or values at every entry node (``entry``, ``entry_values.EntryValues``;
    then ``completion`` is None)."""

    completion: torch.Tensor | None  # (K, n_cells, G)
    executor: OptionExecutor
    entry: EntryValues | None = None

    @property
    def n_tiles(self) -> int:
        return len(self.entry.context) if self.completion is None else self.completion.shape[0]

    @property
    def n_goals(self) -> int:
        return self.executor.library.n_goals

    def parts(self, state: torch.Tensor, tile: torch.Tensor, cell: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(V_g(f_k(s)), C(k, c, g))`` of every option for cars entering ``tile`` through ``cell``, each ``(N, G)``;
        with entry values, ``(steps_g, onward_k)`` interpolated at the state (``EntryValues.parts``; ``cell`` unused).
        A car away from every entry node (re-deciding inside a tile after a cut-off) scores its options' true costs
        ``V_g(s)`` plus ``failure_cost``: the option that leaves the tile soonest."""
        if self.entry is not None:
            steps, onward, known = self.entry.parts(self.executor.frames.to_local(state, tile), tile)
            if not bool(known.all()):  # re-deciding inside a tile, away from every entry node: the true costs
                steps = torch.where(known[:, None], steps, self.executor.true_costs(state, tile))
            return steps, onward
        return self.executor.true_costs(state, tile), self.completion[tile, cell]

    def scores(self, state: torch.Tensor, tile: torch.Tensor, cell: torch.Tensor) -> torch.Tensor:
        """``V_g(f_k(s)) + C(k, c, g)`` of every option for cars entering ``tile`` through ``cell``, ``(N, G)``."""
        cost, completion = self.parts(state, tile, cell)
        return cost + completion

    def entry_value(self, state: torch.Tensor, tile: torch.Tensor, cell: torch.Tensor) -> torch.Tensor:
        """``min_g V_g(f_k(s)) + C(k, c, g)``, ``(N,)``."""
        return self.scores(state, tile, cell).amin(1)


class Decisions(NamedTuple):
    """The controller's option choices, one row per decision, in time order within each car; each field ``(D,)``.

    Attributes:
        car: the car that decided.
        step: the car's step when it decided (0: the start state).
        tile, cell: the abstract state ``(k, c)``.
        option: the option chosen, ``g``.
        predicted_steps: its true cost ``V_g(f_k(s))`` at the state it was chosen in (with entry values, the steps
            the option model recorded from the state's corners, interpolated).
        predicted_completion: ``C(k, c, g)``, the predicted cost from its end to the finish.
        steps: the steps it then took, to the next decision of the car (or to the controller's last step).
        cut_off: it was cut off at the step limit (the car's next decision was a re-decision in the same tile).
        redecided: this decision followed a cut-off (same tile, same cell).
    """

    car: torch.Tensor
    step: torch.Tensor
    tile: torch.Tensor
    cell: torch.Tensor
    option: torch.Tensor
    predicted_steps: torch.Tensor
    predicted_completion: torch.Tensor
    steps: torch.Tensor
    cut_off: torch.Tensor
    redecided: torch.Tensor

    def to_json(self) -> dict:
        """Columns as lists (results.json: ``hrl.decisions``); the floats rounded to 1e-4 steps."""
        out = {}
        for name, column in self._asdict().items():
            values = column.tolist()
            out[name] = [round(v, 4) for v in values] if column.is_floating_point() else values
        return out


def lookahead_scores(policy: AbstractPolicy, state: torch.Tensor, tile: torch.Tensor, depth: int, expand: int,
                     slack: int, step_limit: int, failure_cost: float) -> torch.Tensor:
    """``(N, G)``: every option's cost to the finish from cars at tile entries, found by running the options on the
    track (``executor.run_options``) ``depth`` tiles ahead and reading the learned values beyond.

    Depth 1: ``Q(s, g) = steps_g(s) + min_g' [V_g'(s'_g) + C(k + 1, c'_g, g')]``, with ``s'_g`` where option ``g``
    really ends from ``s`` (0 past the finish, ``failure_cost`` when it is cut off ``slack`` steps after its true
    cost predicts, or at ``step_limit``). Depth 2 replaces the ``min`` of the ``expand`` best options by running
    every option of the next tile from ``s'_g`` in turn. Options that cannot finish in time score ``inf``. So the
    choice depends on the entry state itself, not only on its cell, and on the options' realised steps.
    """
    n, g = state.shape[0], policy.n_goals
    n_tiles = policy.n_tiles
    executor = policy.executor
    costs = executor.true_costs(state, tile)  # (N, G)
    limit = (costs.reshape(-1).ceil() + slack).clamp(max=step_limit).long()
    limit = torch.where(costs.reshape(-1) >= step_limit, 0, limit)  # not run: it cannot finish in time
    ran = run_options(executor, state.repeat_interleave(g, 0), tile.repeat_interleave(g), torch.arange(g).repeat(n),
                      limit)
    going = ~ran.finished & ~ran.failed & (limit > 0)
    onward = torch.where(ran.finished, 0.0, failure_cost)
    idx = going.nonzero().flatten()
    if len(idx):
        end, nxt = ran.state.index_select(0, idx), ran.tile.index_select(0, idx).clamp(max=n_tiles - 1)
        cell = executor.exit_cell(end, tile.repeat_interleave(g).index_select(0, idx))
        value = policy.scores(end, nxt, cell).amin(1)  # depth 1: the learned values beyond
        if depth > 1:
            first = (ran.steps.float() + onward.index_copy(0, idx, value)).masked_fill(limit == 0, float("inf"))
            best = first.view(n, g).argsort(dim=1, stable=True)[:, :expand] + torch.arange(n)[:, None] * g
            sub = torch.isin(idx, best.reshape(-1)).nonzero().flatten()
            if len(sub):
                value = value.index_copy(0, sub, lookahead_scores(
                    policy, end.index_select(0, sub), nxt.index_select(0, sub), depth - 1, expand, slack, step_limit,
                    failure_cost).amin(1))
        onward = onward.index_copy(0, idx, value)
    q = (ran.steps.float() + onward).masked_fill(limit == 0, float("inf"))
    return q.view(n, g)


@dataclass(frozen=True)
class ControllerSettings:
    """How the HRL controller chooses options (config ``controller``; see ``lookahead_scores``).

    Attributes:
        lookahead: tiles each option is run ahead on the track at a tile entry (0: ``argmin_g V_g(s) + C(k, c, g)``).
        expand: at depth 2 and beyond, the best options run a tile further.
        slack: a simulated option is cut off this many steps after its true cost predicts.
        centre_tie: steps: among the options whose score is within this of the least, take the one whose goal cell
            is nearest the lane's centre and straight on (``centre_distance``); 0 takes the least score.
        cruise_tie: steps: the same on a straight tile with ``cruise_ahead`` straights after it (or the finish), with
            the top speed block first (``cruise_distance``); 0 uses ``centre_tie`` there too.
        cruise_ahead: straight tiles (or the finish) that must follow a straight for ``cruise_tie`` to apply.
    """

    lookahead: int = 2
    expand: int = 8
    slack: int = 10
    centre_tie: float = 0.25
    cruise_tie: float = 1.0
    cruise_ahead: int = 2

    @classmethod
    def argmin(cls) -> ControllerSettings:
        """The plain ``argmin_g V_g(s) + C(k, c, g)`` of SPEC section 5: no look-ahead, no ties."""
        return cls(lookahead=0, centre_tie=0.0, cruise_tie=0.0)

    def __post_init__(self):
        if not isinstance(self.lookahead, int) or isinstance(self.lookahead, bool) or not 0 <= self.lookahead <= 3:
            raise ConfigError(f"controller.lookahead must be 0, 1, 2 or 3 tiles; got {self.lookahead!r}")
        check_positive_int("controller.expand", self.expand)
        for key, unit in (("slack", "steps"), ("cruise_ahead", "tiles")):
            value = getattr(self, key)
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                raise ConfigError(f"controller.{key} must be an integer >= 0 ({unit}); got {value!r}")
        for key in ("centre_tie", "cruise_tie"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value < float("inf"):
                raise ConfigError(f"controller.{key} must be a number of steps >= 0; got {value!r}")


def centre_distance(partition) -> torch.Tensor:
    """``(G,)``: how far each goal cell is from the lane's centre and from straight on, in blocks (the L1 distance of
    its lateral and heading blocks to the middle ones)."""
    b = partition.blocks(torch.arange(partition.n_cells)).float()
    return (b[:, 0] - (partition.n_u - 1) / 2).abs() + (b[:, 1] - (partition.n_h - 1) / 2).abs()


def cruise_distance(partition) -> torch.Tensor:
    """``(G,)``: ``centre_distance``, with every goal cell below the top speed block ranked after all of the top's."""
    b = partition.blocks(torch.arange(partition.n_cells))
    slow = (b[:, 2] < partition.n_v - 1).float()
    return centre_distance(partition) + slow * (partition.n_u + partition.n_h)


def cruising(tiles: str, ahead: int) -> torch.Tensor:
    """``(K,)`` bool: tile ``k`` is a straight followed by ``ahead`` more straights (past the last tile counts as
    straight: the finish line is crossed straight on)."""
    padded = tiles + "S" * ahead
    return torch.tensor([all(t == "S" for t in padded[k:k + ahead + 1]) for k in range(len(tiles))])


def choose(scores: torch.Tensor, centre: torch.Tensor, tie: float | torch.Tensor) -> torch.Tensor:
    """``(N,)``: the option of each row of ``scores (N, G)`` with the least score or, with ``tie > 0``, the one
    nearest the centre (``centre``, ``(G,)`` or per row ``(N, G)``) among those within ``tie`` (a number or ``(N,)``)
    of the least, the least score among equals. A row whose tie is 0 takes the plain argmin (its first least)."""
    if not torch.is_tensor(tie) and tie <= 0:
        return scores.argmin(1)
    tie = torch.as_tensor(tie, dtype=scores.dtype).reshape(-1, 1)
    near = scores <= scores.amin(1, keepdim=True) + tie
    distance = centre.expand_as(scores).masked_fill(~near, float("inf"))
    chosen = scores.masked_fill(distance > distance.amin(1, keepdim=True), float("inf")).argmin(1)
    return torch.where(tie[:, 0] > 0, chosen, scores.argmin(1))


class HRLController:
    """Greedy hierarchical execution: pick an option at each tile entry, follow it until the tile changes.

    With ``settings.lookahead=0`` a car picks ``argmin_g V_g(s) + C(k, c, g)`` (SPEC section 5); with a lookahead of
    1 or more tiles it picks the least ``lookahead_scores``: each option run on the track from where the car is,
    the learned values beyond. With ``settings.centre_tie`` it takes, among the options that close to the least,
    the one nearest the lane's centre and straight on (``choose``): near-ties among lateral goal cells otherwise go
    to the first cell in cell order, and the car weaves down the straights. On a straight with ``cruise_ahead``
    more straights (or the finish) after it, ``settings.cruise_tie`` takes over: among the options within that many
    steps of the least, the top speed block first, then the centre (``cruise_distance``). There a car that keeps top
    speed straight on covers the tile in the fewest steps the physics allows, and the scores (step counts
    interpolated between nodes, completion means over a cell) cannot tell options apart by less than a step.

    An option still running after ``option_step_limit`` steps in its tile is cut off as failed (SPEC 4): the car
    then picks again from where it is, among the options of that tile that have not failed it yet.

    Every decision is recorded (one batched append per step that has any, read back by ``decisions()``): the tile,
    cell, option, its predicted cost and completion, and afterwards the steps it took. ``cpu_s`` sums the CPU time
    spent in ``act`` (choosing options, the look-ahead, the options' greedy actions; not the simulator's steps).
    """

    def __init__(self, policy: AbstractPolicy, option_step_limit: int, settings: ControllerSettings | None = None,
                 failure_cost: float = 1000.0):
        settings = ControllerSettings() if settings is None else settings
        self.policy = policy
        self.executor = policy.executor
        self.option_step_limit = option_step_limit
        self.settings, self.failure_cost = settings, failure_cost
        # per tile: the tie and the goal cells' order of preference within it (choose), the cruise tie's on the
        # cruising tiles, the centre tie's elsewhere
        partition, tiles = policy.executor.library.partition, policy.executor.frames.track.tiles
        cruise = cruising(tiles, settings.cruise_ahead) & (settings.cruise_tie > 0)
        self.tie = torch.where(cruise, float(settings.cruise_tie), float(settings.centre_tie))  # (K,)
        self.preference = torch.where(cruise[:, None], cruise_distance(partition), centre_distance(partition))  # (K, G)

    def reset(self, state: torch.Tensor, tile: torch.Tensor) -> None:
        self.tile = torch.full_like(tile, -1)
        self.goal = torch.zeros_like(tile)
        self.cell = torch.zeros_like(tile)
        self.age = torch.zeros_like(tile)
        self.failed = torch.zeros(len(tile), self.policy.n_goals, dtype=torch.bool)
        self.goals: list[int] = []
        self.cutoffs = 0
        self.t = 0  # act() calls since reset: every car's step
        self._records: list[tuple[torch.Tensor, ...]] = []
        self.cpu_s = 0.0  # this thread's CPU seconds inside act() since reset: the controller's own cost

    def act(self, state: torch.Tensor, tile: torch.Tensor) -> torch.Tensor:
        start = time.thread_time()
        action = self._act(state, tile)
        self.cpu_s += time.thread_time() - start
        return action

    def _act(self, state: torch.Tensor, tile: torch.Tensor) -> torch.Tensor:
        entering = tile != self.tile
        stuck = ~entering & (self.age >= self.option_step_limit)
        if bool(entering.any()):
            left = (tile - 1).clamp(min=0)
            self.cell = torch.where(entering, torch.where(tile > 0, self.executor.exit_cell(state, left), 0), self.cell)
            self.failed[entering] = False
        if bool(stuck.any()):
            self.failed[stuck, self.goal[stuck]] = True
            self.failed[self.failed.all(1)] = False  # every option failed here: let them all try again
            self.cutoffs += int(stuck.sum())
        decide = entering | stuck
        if bool(decide.any()):  # only the deciding cars are scored
            idx = decide.nonzero().flatten()
            at, in_tile = state.index_select(0, idx), tile.index_select(0, idx)
            cost, completion = self.policy.parts(at, in_tile, self.cell.index_select(0, idx))
            scores = cost + completion  # AbstractPolicy.scores, its parts kept for the record
            if self.settings.lookahead > 0:
                st = self.settings
                scores = lookahead_scores(self.policy, at, in_tile, st.lookahead, st.expand, st.slack,
                                          self.option_step_limit, self.failure_cost)
            chosen = choose(scores.masked_fill(self.failed.index_select(0, idx), float("inf")),
                            self.preference.index_select(0, in_tile), self.tie.index_select(0, in_tile))
            self.goal = self.goal.index_copy(0, idx, chosen)  # distinct cars
            self.age = self.age.index_fill(0, idx, 0)
            self.goals.append(int(self.goal[0]))
            self._record(idx, tile, cost, completion, stuck)
        self.tile = tile.clone()
        self.age = self.age + 1
        self.t += 1
        return self.executor.act(state, tile, self.goal)

    def _record(self, car: torch.Tensor, tile: torch.Tensor, cost: torch.Tensor, completion: torch.Tensor,
                stuck: torch.Tensor) -> None:
        """Record the decisions of cars ``car (D,)``; ``cost``, ``completion``: their ``parts``, ``(D, G)``."""
        goal = self.goal.index_select(0, car)[:, None]
        self._records.append((car, torch.full_like(car, self.t), tile.index_select(0, car),
                              self.cell.index_select(0, car), goal[:, 0], cost.gather(1, goal)[:, 0],
                              completion.gather(1, goal)[:, 0], stuck.index_select(0, car)))

    def decisions(self) -> Decisions:
        """Every decision since ``reset``, grouped by car and in time order within each (``Decisions``)."""
        if not self._records:
            empty = torch.zeros(0, dtype=torch.long)
            return Decisions(empty, empty, empty, empty, empty, empty.float(), empty.float(), empty,
                             empty.bool(), empty.bool())
        car, step, tile, cell, option, cost, completion, redecided = (torch.cat(c) for c in zip(*self._records))
        order = torch.sort(car, stable=True).indices  # records are appended in time order: stable keeps it per car
        car, step, tile, cell, option, cost, completion, redecided = (
            c[order] for c in (car, step, tile, cell, option, cost, completion, redecided))
        same_car_next = torch.cat([car[1:] == car[:-1], torch.zeros(1, dtype=torch.bool)])
        next_step = torch.cat([step[1:], step.new_full((1,), self.t)])
        steps = torch.where(same_car_next, next_step, self.t) - step
        cut_off = same_car_next & torch.cat([redecided[1:], redecided.new_zeros(1)])
        return Decisions(car, step, tile, cell, option, cost, completion, steps, cut_off, redecided)
