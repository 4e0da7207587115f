"""Every rule of the hierarchical lap controller (``ta_torch.policy``) against an independent reference, fast.

Random option libraries on a 0.25 m grid (and one learned there, about 2 s) with hand-built completion values; the
references are written out here: each option run alone on the track with ``executor.run_options`` and scored by the
rules of ``lookahead_scores``' docstring, a brute-force ``choose``, block distances and cruising tiles from their
definitions, the controller's decisions of a scripted drive written out step by step.

Mutants of ``policy.py`` applied by hand (then reverted), each with the tests here that fail under it:
    lookahead_scores (test_lookahead_scores_*, test_an_option_whose_true_cost_is_the_step_limit_is_not_run):
        a cut-off option scored 0 onward; a cut-off option reading the values beyond where it stopped; a finished
        option reading the last tile's values or scoring ``failure_cost``; a constant for ``failure_cost``; no
        slack; slack twice; ``floor`` for ``ceil``; no clamp at ``step_limit``; options that cannot finish in time
        run anyway, or scored 0 (no inf); ``cost > step_limit`` for ``>=`` (the constant-cost test alone);
        ``amax`` beyond; the exit cell in the next tile's frame; the expand step skipped; the worst options
        expanded; one fewer expanded; options not run ranked as ``failure_cost`` for the expansion (the seed-15
        case alone); the expansion at depth 1 always, expanding 8, without slack, or with another failure cost
        in the recursion (the depth-3 learned-options test for the depth and ``expand`` ones)
    choose (test_choose_is_the_brute_force_tie_rule): no within-tie filter; ``<`` for ``<=``; edge cell first;
        the first index among equally central cells; a zero-tie row not the plain argmin
    centre_distance / cruise_distance (test_centre_and_cruise_distances_are_block_distances): ``n_u`` for
        ``n_u - 1``; the heading term dropped; negated; slow weight ``n_u``; "slow" as the lowest block only
    cruising (test_cruising_is_a_run_of_straights, test_controller_ties_per_tile): ``ahead`` off by one either
        way. (No padding past the finish is an equivalent mutant: the slice stops at the end of the string.)
    ControllerSettings (test_controller_settings_accept_their_edges): ``lookahead <= 2``; 0 refused for
        ``slack``/``cruise_ahead``; inf ties accepted; bool lookahead accepted; ``expand`` unchecked
    HRLController.act and decisions (test_scripted_drive_*, test_batched_cars_*, test_a_car_keeps_*): entering
        only on the first step; stuck never; ``age > limit``; stuck without ``~entering``; age not reset at a
        decision; failed options not masked; failed never reset when all failed; the all-failed reset, the
        entry reset or a cut-off's mark applied to every car; failed kept on entering; the exit cell of the
        entered tile; tile 0 not cell 0; the cell recomputed on a re-decision, or for every car when one enters;
        every car taking the fresh choice when one decides; records unsorted by car, one step late, of the
        cheapest option's cost or the least completion, steps off by one, ``cut_off = redecided``, redecided
        never set
    ties per tile (test_controller_ties_per_tile): ``-centre_distance`` as the preference; cruise tie on every
        tile, nowhere, with ``cruise_ahead + 1``, or without the ``cruise_tie > 0`` guard; ties ignored; the
        centre order on cruising tiles; tile 0's tie everywhere
    lookahead in the controller (test_controller_lookahead_chooses_by_the_reference_scores): lookahead ignored;
        the step limit or failure cost not passed; ``lookahead``/``expand`` swapped; the failed mask applied
        before the lookahead scores replace the learned ones
"""

from __future__ import annotations

import functools
import math

import pytest
import torch

from ta_torch import option_learning
from ta_torch.domain import GridSpacing, TrackDomain
from ta_torch.executor import OptionExecutor, run_options
from ta_torch.frames import TrackFrames
from ta_torch.learners.settings import ValueIteration
from ta_torch.option_learning import learn_library
from ta_torch.option_tables import Table
from ta_torch.options import OptionLibrary, OptionSet
from ta_torch.partition import Partition, PseudoReward
from ta_torch.policy import (
    AbstractPolicy,
    ControllerSettings,
    HRLController,
    centre_distance,
    choose,
    cruise_distance,
    cruising,
    lookahead_scores,
)
from ta_torch.track import make_track

SPACING = GridSpacing(dx=0.25, dy=0.25)
INF = float("inf")


def executor(tiles: str, partition: Partition, scale: float, seed: int = 0) -> OptionExecutor:
    """Random options (true costs in ``[0, scale)``) on a track of ``tiles``."""
    library = option_learning.random_library(SPACING, partition, torch.Generator().manual_seed(seed), scale=scale)
    return OptionExecutor(library, TrackFrames(make_track(tiles)))


def states(ex: OptionExecutor, n: int, seed: int, tile: torch.Tensor | None = None):
    """``n`` states uniform over the track's tiles (or in ``tile``)."""
    return TrackDomain(ex.frames.track, SPACING).sample(n, torch.Generator().manual_seed(seed), tile)


# ---------------------------------------------------------------------------------------------- lookahead_scores


def reference_scores(policy, s, k, depth, expand, slack, step_limit, failure_cost, tally=None) -> list[float]:
    """``lookahead_scores`` of one car at ``s (4,)`` in tile ``k``, each option run alone, in Python floats."""
    ex = policy.executor
    n_goals = policy.completion.shape[2]
    tile = torch.tensor([k])
    costs = ex.true_costs(s[None], tile)[0].tolist()
    first, ends = [], [None] * n_goals
    for g in range(n_goals):
        if costs[g] >= step_limit:  # cannot finish in time: not run
            first.append(INF)
            _count(tally, "not run")
            continue
        limit = min(step_limit, math.ceil(costs[g]) + slack)
        ran = run_options(ex, s[None], tile, torch.tensor([g]), limit)
        steps = int(ran.steps[0])
        assert 0 < steps <= limit
        if bool(ran.finished[0]):
            first.append(float(steps))
            _count(tally, "finished")
        elif steps == limit and int(ran.tile[0]) == k:  # still in its tile at its limit: cut off
            first.append(steps + failure_cost)
            _count(tally, "cut off at step_limit" if limit == step_limit else "cut off after slack")
        else:
            nxt = int(ran.tile[0])
            assert nxt == k + 1
            cell = ex.exit_cell(ran.state, tile)  # in the frame of the tile it left
            first.append(steps + float(policy.scores(ran.state, torch.tensor([nxt]), cell).min()))
            ends[g] = (steps, ran.state[0], nxt)
            _count(tally, "went on")
    if depth == 1:
        return first
    out = list(first)
    for g in sorted(range(n_goals), key=lambda g: first[g])[:expand]:  # stable: ties by option index
        if ends[g] is not None:
            steps, end, nxt = ends[g]
            out[g] = steps + min(reference_scores(policy, end, nxt, depth - 1, expand, slack, step_limit,
                                                  failure_cost, tally))
            _count(tally, "expanded")
    return out


def reference_table(policy, s, k, depth, expand, slack, step_limit, failure_cost, tally=None) -> torch.Tensor:
    """``(N, G)`` float64: ``reference_scores`` of every car ``s[i]`` in tile ``k[i]``."""
    return torch.tensor([reference_scores(policy, s[i], int(k[i]), depth, expand, slack, step_limit, failure_cost,
                                          tally) for i in range(len(k))], dtype=torch.float64)


def _count(tally, key):
    if tally is not None:
        tally[key] = tally.get(key, 0) + 1


@pytest.mark.parametrize("depth, expand, slack, step_limit, failure_cost, seed",
                         [(1, 8, 0, 6, 500.0, 1), (1, 8, 2, 5, 500.0, 1), (2, 2, 1, 6, 500.0, 1),
                          (2, 1, 1, 3, 2.0, 15), (3, 1, 0, 6, 500.0, 1)])
def test_lookahead_scores_match_a_reference_run_of_each_option(depth, expand, slack, step_limit, failure_cost, seed):
    """Uniformly drawn states on a short course, random options (true costs 0..4 steps) and completion values: every
    option's score is its realised steps plus 0 past the finish, ``failure_cost`` when cut off (``slack`` steps after
    its true cost or at ``step_limit``), the least score of the next tile beyond, inf when not run; deeper, the
    ``expand`` best options' values beyond are the next tile's look-ahead (the options not run ranked last, after
    cut-off ones of a small failure cost). Each branch is taken."""
    ex = executor("SLS", Partition(3, 1, 1), scale=4.0)
    completion = torch.rand(3, 3, 3, generator=torch.Generator().manual_seed(2)) * 6
    policy = AbstractPolicy(completion, ex)
    n = 40 if depth == 1 else 24
    s, k = states(ex, n, seed=seed)
    got = lookahead_scores(policy, s, k, depth, expand, slack, step_limit, failure_cost)
    assert got.shape == (n, 3)
    tally: dict = {}
    want = reference_table(policy, s, k, depth, expand, slack, step_limit, failure_cost, tally)
    assert torch.equal(torch.isinf(got), torch.isinf(want))
    finite = torch.isfinite(want)
    assert torch.allclose(got[finite].double(), want[finite], atol=1e-3), (got, want)
    needed = {"finished", "went on", "cut off after slack"} | ({"expanded"} if depth > 1 else {"not run"})
    if step_limit == 3:
        needed |= {"not run", "cut off at step_limit"}
    assert needed <= set(tally), tally
    if depth > 1:  # the expansion changes some scores: skipping it would be seen
        shallow = lookahead_scores(policy, s, k, 1, expand, slack, step_limit, failure_cost)
        assert not torch.equal(shallow, got)


def test_lookahead_scores_cut_off_at_the_step_limit():
    """A slack past every option's cost: the options still in their tile at ``step_limit`` are cut off there."""
    ex = executor("SLS", Partition(3, 1, 1), scale=4.0)
    policy = AbstractPolicy(torch.rand(3, 3, 3, generator=torch.Generator().manual_seed(3)) * 6, ex)
    s, k = states(ex, 30, seed=4)
    got = lookahead_scores(policy, s, k, 1, 8, 50, 3, 700.0)
    tally: dict = {}
    want = reference_table(policy, s, k, 1, 8, 50, 3, 700.0, tally)
    assert {"cut off at step_limit", "not run", "went on"} <= set(tally), tally
    finite = torch.isfinite(want)
    assert torch.equal(finite, torch.isfinite(got)) and torch.allclose(got[finite].double(), want[finite], atol=1e-3)
    assert bool((got[finite] >= 700).any())  # some at 3 + 700


def constant_cost_executor(tiles: str, costs: list[float]) -> OptionExecutor:
    """Random options whose true costs are ``costs[g]`` everywhere (interpolation keeps whole numbers exact)."""
    library = executor(tiles, Partition(1, 1, len(costs)), scale=4.0).library
    sets = {kind: OptionSet(kind, opts.grid, opts.policy, Table(opts.v_true.nodes, torch.tensor(costs).expand(
        opts.v_true.shape[0], len(costs)).clone(), (len(costs),))) for kind, opts in library.sets.items()}
    library = OptionLibrary(library.spacing, library.partition, library.pseudo, {"name": "constant"}, sets)
    return OptionExecutor(library, TrackFrames(make_track(tiles)))


def test_an_option_whose_true_cost_is_the_step_limit_is_not_run():
    """True costs of exactly 3 and 2 steps with a step limit of 3: the first cannot finish in time (inf), the second
    runs to its limit (2 steps and the slack, at most 3)."""
    ex = constant_cost_executor("SLS", [3.0, 2.0])
    policy = AbstractPolicy(torch.ones(3, 2, 2), ex)
    s, k = states(ex, 20, seed=6)
    assert bool((ex.true_costs(s, k) == torch.tensor([3.0, 2.0])).all(1).any())
    got = lookahead_scores(policy, s, k, 1, 8, 5, 3, 100.0)
    exact = ex.true_costs(s, k) == torch.tensor([3.0, 2.0])  # (cars by the walls read some uncovered nodes)
    assert bool(torch.isinf(got[exact[:, 0], 0]).all()) and bool(torch.isfinite(got[exact[:, 1], 1]).all())
    want = reference_table(policy, s, k, 1, 8, 5, 3, 100.0)
    assert torch.equal(torch.isinf(got), torch.isinf(want))
    finite = torch.isfinite(want)
    assert torch.allclose(got[finite].double(), want[finite], atol=1e-3)


@functools.cache
def learned_executor() -> OptionExecutor:
    """Options learned by value iteration on a 0.25 m grid (3 lateral goal sets): they drive across tiles."""
    library = learn_library(SPACING, Partition(3, 1, 1), PseudoReward(), ValueIteration())
    return OptionExecutor(library, TrackFrames(make_track("SLSS")))


def test_lookahead_scores_three_tiles_ahead_with_learned_options():
    """Learned options, which cross tiles and finish: depth 3 expands the best option of the next tile's look-ahead
    a tile further again (so it differs from depth 2), as the reference does."""
    ex = learned_executor()
    policy = AbstractPolicy(torch.rand(4, 3, 3, generator=torch.Generator().manual_seed(2)) * 6, ex)
    s, k = states(ex, 12, seed=1)
    got = lookahead_scores(policy, s, k, 3, 1, 2, 30, 500.0)
    tally: dict = {}
    want = reference_table(policy, s, k, 3, 1, 2, 30, 500.0, tally)
    assert {"went on", "finished", "expanded", "cut off after slack"} <= set(tally), tally
    assert torch.allclose(got.double(), want, atol=1e-3), (got, want)
    assert not torch.equal(got, lookahead_scores(policy, s, k, 2, 1, 2, 30, 500.0))


# ---------------------------------------------------------------------------------------------- choose and ties


def brute_choose(scores: list[float], centre: list[float], tie: float) -> int:
    best = min(scores)
    if tie <= 0:
        return scores.index(best)
    near = [g for g, v in enumerate(scores) if v <= best + tie]
    central = min(centre[g] for g in near)
    pick = [g for g in near if centre[g] == central]
    return min(pick, key=lambda g: (scores[g], g))


def test_choose_is_the_brute_force_tie_rule():
    """Random quarter-step scores (exact ties on the edge of the tie), a few infs, random per-row preferences and
    ties (some 0): ``choose`` is the rule written out."""
    gen = torch.Generator().manual_seed(0)
    n, g = 400, 6
    scores = torch.randint(0, 12, (n, g), generator=gen).float() / 4
    scores[torch.rand(n, g, generator=gen) < 0.1] = INF
    scores[:, 0] = torch.randint(0, 12, (n,), generator=gen).float() / 4  # one finite score a row
    centre = torch.randint(0, 3, (n, g), generator=gen).float()
    tie = torch.randint(0, 5, (n,), generator=gen).float() / 4
    got = choose(scores, centre, tie)
    want = [brute_choose(scores[i].tolist(), centre[i].tolist(), float(tie[i])) for i in range(n)]
    assert got.tolist() == want
    # one number as the tie and one preference for all rows
    for t in (0.0, 0.5):
        want = [brute_choose(scores[i].tolist(), centre[0].tolist(), t) for i in range(n)]
        assert choose(scores, centre[0], t).tolist() == want


def test_centre_and_cruise_distances_are_block_distances():
    """``centre_distance``: the L1 distance of a cell's lateral and heading blocks to the middle ones;
    ``cruise_distance``: the same, every cell below the top speed block after all of the top's."""
    for part in (Partition(3, 3, 1), Partition(4, 1, 2), Partition(2, 5, 3), Partition(5, 5, 4)):
        centre, cruise = centre_distance(part).tolist(), cruise_distance(part).tolist()
        want = []
        for bu in range(part.n_u):  # cells numbered (bu * n_h + bh) * n_v + bv
            for bh in range(part.n_h):
                for bv in range(part.n_v):
                    want.append((abs(bu - (part.n_u - 1) / 2) + abs(bh - (part.n_h - 1) / 2), bv == part.n_v - 1))
        assert centre == [d for d, _ in want], part
        top = [cruise[c] for c in range(part.n_cells) if want[c][1]]
        slow = [cruise[c] for c in range(part.n_cells) if not want[c][1]]
        assert not slow or max(top) < min(slow), part
        for c in range(part.n_cells):  # within each speed class, the centre's order
            for d in range(part.n_cells):
                if want[c][1] == want[d][1]:
                    assert (cruise[c] < cruise[d]) == (centre[c] < centre[d])


def test_cruising_is_a_run_of_straights():
    gen = torch.Generator().manual_seed(0)
    for _ in range(60):
        n = int(torch.randint(1, 9, (1,), generator=gen))
        tiles = "".join("SLR"[int(i)] for i in torch.randint(0, 3, (n,), generator=gen))
        ahead = int(torch.randint(0, 4, (1,), generator=gen))
        want = [tiles[k] == "S" and all(tiles[j] == "S" for j in range(k + 1, min(n, k + ahead + 1)))
                for k in range(n)]
        assert cruising(tiles, ahead).tolist() == want, (tiles, ahead)
    assert cruising("SSSS", 3).tolist() == [True] * 4 and cruising("SSSL", 3).tolist() == [False] * 3 + [False]


def test_controller_settings_accept_their_edges():
    from ta_torch.errors import ConfigError

    for good in ({"lookahead": 0}, {"lookahead": 3}, {"expand": 1}, {"slack": 0}, {"cruise_ahead": 0},
                 {"centre_tie": 0}, {"cruise_tie": 0.0}, {"centre_tie": 1e9}):
        ControllerSettings(**good)
    for bad in ({"lookahead": -1}, {"lookahead": True}, {"lookahead": 1.0}, {"expand": -2}, {"expand": True},
                {"slack": 1.5}, {"slack": False}, {"centre_tie": INF}, {"cruise_tie": INF}, {"cruise_tie": None},
                {"cruise_ahead": True}):
        with pytest.raises(ConfigError, match=f"controller.{next(iter(bad))}"):
            ControllerSettings(**bad)


# ---------------------------------------------------------------------------------------------- the controller


def flat_costs_executor(tiles: str, partition: Partition) -> OptionExecutor:
    """Random options whose true costs are below 0.001 steps: the scores are the completion values."""
    return executor(tiles, partition, scale=1e-3, seed=1)


def world(ex: OptionExecutor, tile: int, lx: float, ly: float, v: float = 0.2) -> torch.Tensor:
    """``(1, 4)`` world state of a car at option-frame ``(lx, ly)`` of ``tile``, heading along its entry."""
    return ex.frames.to_world(torch.tensor([[lx, ly, 0.0, v]], dtype=torch.float64), torch.tensor([tile]))


def scripted_completion(ex: OptionExecutor, cells: dict[int, int]) -> torch.Tensor:
    """Completion values ``(3, 3, 3)`` with each tile's option order at its entry cell ``cells[k]`` and another
    order at every other cell: tile 0: 1, 2, 0; tile 1: 1, 0, 2; tile 2: 0, ... (elsewhere option 2 or 0 first)."""
    at_cell = {0: [5.0, 3.0, 4.0], 1: [4.0, 3.0, 6.0], 2: [3.0, 5.0, 4.0]}
    elsewhere = {0: [3.0, 5.0, 4.0], 1: [6.0, 4.0, 3.0], 2: [5.0, 4.0, 3.0]}
    completion = torch.empty(3, 3, 3)
    for k in range(3):
        completion[k] = torch.tensor(elsewhere[k])
        completion[k, cells[k]] = torch.tensor(at_cell[k])
    return completion


def scripted_drive(ex: OptionExecutor):
    """One car's states and tiles for 13 steps on "SRS": tile 0 for steps 0-2, tile 1 (a right turn) for 3-10, tile 2
    for 11-12; the states move within tile 1 (the entry cell is where it entered)."""
    seq = [(0, 0.05, 0.0)] * 3 + [(1, 0.05 + 0.1 * i, 0.3 if i else -0.1) for i in range(8)] + [(2, 0.05, -0.3)] * 2
    s = torch.cat([world(ex, k, lx, ly) for k, lx, ly in seq])
    return s, torch.tensor([k for k, _, _ in seq])


def test_scripted_drive_decides_on_entry_and_cut_off_with_failed_options_masked():
    """``option_step_limit=2``, a car fed states by hand (``act`` needs no physics): a decision at each tile entry
    in the cell it entered through (the exit cell of the tile it left; cell 0 in tile 0), and one every 2 steps
    in a tile, among the options that have not failed there yet (all again once all have failed; none failed
    on entering a tile), each recorded with its predicted cost and completion, steps and cut-off marks."""
    ex = flat_costs_executor("SRS", Partition(3, 1, 1))
    s, k = scripted_drive(ex)
    cells = {0: 0, 1: int(ex.exit_cell(s[3:4], torch.tensor([0]))), 2: int(ex.exit_cell(s[11:12], torch.tensor([1])))}
    # the cells other rules would take are other cells (so a wrong cell changes the choices)
    assert int(ex.exit_cell(s[0:1], torch.tensor([0]))) != 0
    assert int(ex.exit_cell(s[3:4], torch.tensor([1]))) != cells[1]
    assert int(ex.exit_cell(s[11:12], torch.tensor([2]))) != cells[2]
    assert int(ex.exit_cell(s[5:6], torch.tensor([0]))) != cells[1]
    completion = scripted_completion(ex, cells)
    controller = HRLController(AbstractPolicy(completion, ex), 2, ControllerSettings.argmin())
    controller.reset(s[:1], k[:1])
    for t in range(13):
        action = controller.act(s[t:t + 1], k[t:t + 1])
        goal = {0: 1, 1: 1, 2: 2, 3: 1, 4: 1, 5: 0, 6: 0, 7: 2, 8: 2, 9: 1, 10: 1, 11: 0, 12: 0}[t]
        assert int(controller.goal[0]) == goal, t
        assert torch.equal(action, ex.act(s[t:t + 1], k[t:t + 1], torch.tensor([goal])))
    # step, tile, option, redecided, cut_off, steps taken
    rows = [(0, 0, 1, False, True, 2),    # entry of tile 0: order 1, 2, 0
            (2, 0, 2, True, False, 1),    # cut off at 2 steps: option 1 failed
            (3, 1, 1, False, True, 2),    # entry of tile 1: nothing failed; order 1, 0, 2
            (5, 1, 0, True, True, 2),
            (7, 1, 2, True, True, 2),
            (9, 1, 1, True, False, 2),    # all three failed: all again
            (11, 2, 0, False, False, 2)]  # entry of tile 2 at age 2: an entry, not a cut-off
    d = controller.decisions()
    assert d.step.tolist() == [r[0] for r in rows] and d.car.tolist() == [0] * len(rows)
    assert d.tile.tolist() == [r[1] for r in rows]
    assert d.option.tolist() == [r[2] for r in rows] == controller.goals
    assert d.redecided.tolist() == [r[3] for r in rows]
    assert d.cut_off.tolist() == [r[4] for r in rows]
    assert d.steps.tolist() == [r[5] for r in rows] and controller.cutoffs == 4
    assert d.cell.tolist() == [cells[r[1]] for r in rows]
    for i, (t, tile, g, *_) in enumerate(rows):
        assert float(d.predicted_steps[i]) == float(ex.true_costs(s[t:t + 1], k[t:t + 1])[0, g])
        assert float(d.predicted_completion[i]) == float(completion[tile, cells[tile], g])


def test_batched_cars_keep_their_own_failed_options():
    """The scripted car beside one that stays in tile 1 all along, moving about (cut off every 2 steps, all options
    failed at step 6 and again at 12): each keeps its own failed options, entry cell and decisions."""
    ex = flat_costs_executor("SRS", Partition(3, 1, 1))
    s, k = scripted_drive(ex)
    cells = {0: 0, 1: int(ex.exit_cell(s[3:4], torch.tensor([0]))), 2: int(ex.exit_cell(s[11:12], torch.tensor([1])))}
    controller = HRLController(AbstractPolicy(scripted_completion(ex, cells), ex), 2, ControllerSettings.argmin())
    other = torch.cat([world(ex, 1, 0.3, -0.1)] + [world(ex, 1, 0.35, 0.3 if t % 2 else -0.3) for t in range(1, 13)])
    assert int(ex.exit_cell(other[:1], torch.tensor([0]))) == cells[1]  # the scripted car's entry cell of tile 1
    assert {int(ex.exit_cell(other[t:t + 1], torch.tensor([0]))) for t in (3, 11)} != {cells[1]}
    controller.reset(torch.cat([other[:1], s[:1]]), torch.tensor([1, 0]))
    for t in range(13):
        controller.act(torch.cat([other[t:t + 1], s[t:t + 1]]), torch.tensor([1, int(k[t])]))
    d = controller.decisions()
    mine = d.car == 0
    assert d.step[mine].tolist() == [0, 2, 4, 6, 8, 10, 12]
    assert d.option[mine].tolist() == [1, 0, 2, 1, 0, 2, 1]  # tile 1's order at its entry cell, again and again
    assert d.redecided[mine].tolist() == [False] + [True] * 6 and set(d.cell[mine].tolist()) == {cells[1]}
    assert d.step[~mine].tolist() == [0, 2, 3, 5, 7, 9, 11]
    assert d.option[~mine].tolist() == [1, 2, 1, 0, 2, 1, 0]
    assert d.car.tolist() == [0] * 7 + [1] * 7 and d.steps.tolist() == [2] * 6 + [1] + [2, 1, 2, 2, 2, 2, 2]
    assert controller.cutoffs == 6 + 4


def test_controller_ties_per_tile():
    """Cars entering every tile of "SSLS" at once (``cruise_ahead=1``: tiles 0 and 3 cruise), completion values
    built so that the centre tie (0.5 steps, centre first), the cruise tie (1.5 steps, top speed first), the
    argmin and the swapped rules all choose differently; with ``cruise_tie=0`` the centre tie applies there too."""
    part = Partition(3, 1, 2)  # cell = bu * 2 + bv: 0, 1 edge; 2 (slow), 3 (fast) centre; 4, 5 edge
    ex = flat_costs_executor("SSLS", part)
    plain = [10.0, 10.3, 10.4, 11.0, 12.0, 12.0]  # centre tie: 2; argmin 0; edge first 0; cruise rules 1 or 3
    cruise = [10.0, 10.3, 10.4, 11.4, 11.2, 10.2]  # cruise tie 1.5: 3; 0.5: 5 (fast, one block out, least)
    on = cruising("SSLS", 1)
    assert on.tolist() == [True, False, False, True]
    completion = torch.stack([torch.tensor(cruise if c else plain) for c in on.tolist()])[:, None].expand(4, 6, 6)
    policy = AbstractPolicy(completion.contiguous(), ex)
    tiles = torch.arange(4)
    s = torch.cat([world(ex, kk, 0.3, 0.1) for kk in range(4)])

    def chosen(settings):
        controller = HRLController(policy, 50, settings)
        controller.reset(s, tiles)
        controller.act(s, tiles)
        return controller.goal.tolist()

    centre = centre_distance(part).tolist()
    fast_first = [c + (0 if g % 2 else 10) for g, c in enumerate(centre)]
    want = [brute_choose(cruise, fast_first, 1.5), brute_choose(plain, centre, 0.5),
            brute_choose(plain, centre, 0.5), brute_choose(cruise, fast_first, 1.5)]
    assert want == [3, 2, 2, 3] and brute_choose(cruise, fast_first, 0.5) == 5
    assert chosen(ControllerSettings(lookahead=0, centre_tie=0.5, cruise_tie=1.5, cruise_ahead=1)) == want
    assert chosen(ControllerSettings(lookahead=0, centre_tie=0.5, cruise_tie=0.5, cruise_ahead=1)) == [5, 2, 2, 5]
    assert chosen(ControllerSettings(lookahead=0, centre_tie=0.5, cruise_tie=0.0, cruise_ahead=1)) == [2, 2, 2, 2]
    # cruise_ahead=2: only tile 3 cruises (the finish ahead counts as straight), tile 0 takes the centre tie
    assert chosen(ControllerSettings(lookahead=0, centre_tie=0.5, cruise_tie=1.5, cruise_ahead=2)) == [2, 2, 2, 3]
    assert chosen(ControllerSettings(lookahead=0, centre_tie=0.0, cruise_tie=0.0)) == [0, 0, 0, 0]


def test_controller_lookahead_chooses_by_the_reference_scores():
    """Cars at uniformly drawn states entering their tiles: with a lookahead the controller takes the least of the
    reference look-ahead scores (at its own step limit and failure cost, which change the choice here), not of the
    learned values; after a cut-off, the least among the options that have not failed."""
    ex = executor("SLS", Partition(3, 1, 1), scale=4.0)
    completion = torch.rand(3, 3, 3, generator=torch.Generator().manual_seed(2)) * 6
    policy = AbstractPolicy(completion, ex)
    s, k = states(ex, 24, seed=5)

    def reference(depth, expand, limit, failure_cost):
        return reference_table(policy, s, k, depth, expand, 1, limit, failure_cost)

    for depth, expand, limit, failure_cost in ((1, 8, 4, 3.0), (2, 1, 5, 300.0)):
        settings = ControllerSettings(lookahead=depth, expand=expand, slack=1, centre_tie=0.0, cruise_tie=0.0)
        controller = HRLController(policy, limit, settings, failure_cost=failure_cost)
        controller.reset(s, k)
        controller.act(s, k)
        want = reference(depth, expand, limit, failure_cost)
        assert controller.goal.tolist() == want.argmin(1).tolist()
        assert controller.goal.tolist() != policy.scores(s, k, controller.cell).argmin(1).tolist()
        if depth == 1:  # another step limit, the default failure cost: other choices
            assert want.argmin(1).tolist() != reference(1, 8, 100, failure_cost).argmin(1).tolist()
            assert want.argmin(1).tolist() != reference(1, 8, limit, 1000.0).argmin(1).tolist()
            for _ in range(limit - 1):  # to the cut-off (in place: the same states)
                controller.act(s, k)
            first = controller.goal.clone()
            controller.act(s, k)
            masked = want.clone()
            masked[torch.arange(len(k)), first] = INF
            assert controller.goal.tolist() == masked.argmin(1).tolist()
        else:  # one tile further: other choices
            assert want.argmin(1).tolist() != reference(1, 8, limit, failure_cost).argmin(1).tolist()


def test_a_car_keeps_its_option_until_its_next_decision():
    """Two cars, the first entering tile 0 at step 0, the second entering tiles 1 and 2 at steps 0 and 1: at step 1
    the first car has moved to where another option is the least, but it keeps (and drives) the one it chose."""
    ex = executor("SLS", Partition(3, 1, 1), scale=4.0)
    policy = AbstractPolicy(torch.zeros(3, 3, 3), ex)  # the scores are the true costs
    pool, _ = states(ex, 40, seed=7, tile=torch.zeros(40, dtype=torch.long))
    best = ex.true_costs(pool, torch.zeros(40, dtype=torch.long)).argmin(1)
    a0, a1 = pool[0], pool[int((best != best[0]).nonzero()[0])]  # two states of tile 0 with other least options
    b0, b1 = world(ex, 1, 0.3, 0.0), world(ex, 2, 0.05, 0.0)
    controller = HRLController(policy, 50, ControllerSettings.argmin())
    controller.reset(torch.stack([a0, b0[0]]), torch.tensor([0, 1]))
    controller.act(torch.stack([a0, b0[0]]), torch.tensor([0, 1]))
    assert int(controller.goal[0]) == int(best[0])
    state, tile = torch.stack([a1, b1[0]]), torch.tensor([0, 2])
    action = controller.act(state, tile)
    assert int(controller.goal[0]) == int(best[0]) != int(ex.true_costs(a1[None], tile[:1]).argmin())
    assert int(controller.goal[1]) == int(ex.true_costs(b1, tile[1:]).argmin())
    assert torch.equal(action, ex.act(state, tile, torch.tensor([int(best[0]), int(controller.goal[1])])))
    assert controller.decisions().car.tolist() == [0, 1, 1]
