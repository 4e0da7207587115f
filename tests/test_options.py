"""What an option set stores and how greedy execution reads it: successor values instead of action values (the same
actions and true costs, bit for bit), and the airports hierarchy (coarse options far from the exit, each fine
option near it)."""

from __future__ import annotations

import functools
import math

import pytest
import torch

from ta_torch.domain import GridSpacing, OptionDomain
from ta_torch.learners.actions import greedy
from ta_torch.learners.settings import ValueIteration
from ta_torch.learners.value_iteration import value_iteration
from ta_torch.option_learning import band_positions, coarse_actions, learn_library
from ta_torch.option_tables import AirportsPolicy, SuccessorPolicy, Table
from ta_torch.options import OptionSet
from ta_torch.partition import Airports, Partition, PartitionError, PseudoReward

COARSE = GridSpacing(dx=0.125, dy=0.125)


def random_states(kind: str, n: int, seed: int = 0) -> torch.Tensor:
    """``(n, 4)`` option-frame states on the lattices, anywhere in the tile's box."""
    gen = torch.Generator().manual_seed(seed)
    local = torch.rand(n, 4, generator=gen, dtype=torch.float64)
    extent = 2.0 if kind == "L" else 1.0
    local[:, 0] *= extent
    local[:, 1] = local[:, 1] * extent - 0.5
    local[:, 2] = torch.randint(-18, 18, (n,), generator=gen).double() * math.radians(10)
    local[:, 3] = torch.randint(0, 5, (n,), generator=gen).double() * 0.1
    return local


@pytest.mark.parametrize("kind", ["S", "L"])
def test_successor_values_act_and_cost_as_the_full_action_values(kind):
    """An option set of successor values at the live nodes picks the same action as one of every node's 9 action
    costs, and gives the same true costs, bit for bit, at random states (the executor reads only these two)."""
    domain = OptionDomain(kind == "L", COARSE, Partition(3, 2, 1), PseudoReward())
    result = ValueIteration().learn(domain, true_values=True)
    full = OptionSet.from_q(kind, result.q, result.v_true, domain.grid)
    live = domain.live
    compact = OptionSet(kind, domain.grid, SuccessorPolicy(domain.grid, Table(live, result.successor[live], (6,))),
                        Table(live, result.v_true[:, live].t(), (6,)))
    local = random_states(kind, 20_000)
    goal = torch.randint(0, 6, (len(local),), generator=torch.Generator().manual_seed(1))
    crash = torch.rand(len(local), generator=torch.Generator().manual_seed(2)) < 0.5
    assert torch.equal(compact.policy.costs(domain.grid.locate(local), goal),
                       full.policy.costs(domain.grid.locate(local), goal))
    assert torch.equal(compact.greedy_actions(local, goal, crash), full.greedy_actions(local, goal, crash))
    assert torch.equal(compact.true_costs_all_goals(local), full.true_costs_all_goals(local))
    assert compact.v_true.shape[0] == len(live) < domain.n_nodes if kind == "L" else True


# --- airports -----------------------------------------------------------------------------------------------------


AIRPORTS = Airports(3, 1, 2, coarse_n_u=1, coarse_n_h=1, coarse_n_v=2, band=0.5)


@functools.cache
def airports_library():
    return learn_library(COARSE, AIRPORTS, PseudoReward(), ValueIteration())


def test_airports_partition_parents_and_validation():
    assert AIRPORTS.n_cells == 6 and AIRPORTS.coarse().n_cells == 2
    parents = AIRPORTS.parents()
    # the coarse grid splits speeds alone: a fine cell's coarse parent is the one of its speed block
    fine_v = AIRPORTS.blocks(torch.arange(6))[:, 2]
    assert parents.tolist() == fine_v.tolist()
    assert Airports(5, 5, 4).name == "5x5x4-airports-3x3x2-0.5m"
    with pytest.raises(PartitionError, match=r"partition\.coarse_n_v=5 exceeds"):
        Airports(5, 5, 4, coarse_n_v=5)
    with pytest.raises(PartitionError, match=r"must have fewer goal sets than the fine grid 3x1x2"):
        Airports(3, 1, 2, coarse_n_u=3, coarse_n_h=1, coarse_n_v=2)
    with pytest.raises(PartitionError, match=r"partition\.band must be a distance in metres"):
        Airports(5, 5, 4, band=0.0)


@pytest.mark.parametrize("kind", ["S", "L"])
def test_airports_hand_over_to_the_fine_option_near_the_exit(kind):
    """Near the exit (every corner within the band) option g acts on its own successor values; farther out on those
    of its coarse option, the one that holds most of its goal set."""
    library = airports_library()
    opts = library.sets[kind]
    policy = opts.policy
    assert isinstance(policy, AirportsPolicy)
    grid = opts.grid
    near_nodes = band_positions(grid, kind == "L", AIRPORTS.band)
    assert torch.equal(policy.fine.nodes, library.sets[kind].v_true.nodes[near_nodes[opts.v_true.nodes]])
    local = random_states(kind, 20_000, seed=3)
    goal = torch.randint(0, 6, (len(local),), generator=torch.Generator().manual_seed(4))
    corners = grid.locate(local)
    near = policy.near(corners)
    assert 0 < int(near.sum()) < len(local)
    fine_only = SuccessorPolicy(grid, policy.fine)
    coarse_only = SuccessorPolicy(grid, policy.coarse)
    got = opts.greedy_actions(local, goal)
    speed = local[:, 3]
    want_near = greedy(fine_only.costs(corners, goal), speed)
    want_far = greedy(coarse_only.costs(corners, policy.parent[goal]), speed)
    assert torch.equal(got[near], want_near[near])
    assert torch.equal(got[~near], want_far[~near])
    # a state whose x lies in the band on a straight is near; half a metre before it, far
    if kind == "S":
        probe = torch.tensor([[0.95, 0.0, 0.0, 0.2], [0.2, 0.0, 0.0, 0.2]], dtype=torch.float64)
        assert policy.near(grid.locate(probe)).tolist() == [True, False]


def test_airports_values_are_those_of_the_policy_they_run():
    """Beyond the band the fine options take their coarse option's greedy action at every node: their values and true
    costs there are that action's cost, ``1 + U[row(n, a)]`` (a one-step check of the composite policy)."""
    from ta_torch.learners.value_iteration import successor_rows

    domain = OptionDomain(False, COARSE, AIRPORTS, PseudoReward())
    coarse_domain = OptionDomain(False, COARSE, AIRPORTS.coarse(), PseudoReward())
    coarse = value_iteration(coarse_domain, true_values=True)
    action = coarse_actions(domain.grid, coarse.successor, domain.live)[:, AIRPORTS.parents()]
    library = airports_library()
    opts = library.sets["S"]
    grid = opts.grid
    far = ~band_positions(grid, False, AIRPORTS.band)
    # the fine options' true costs at far nodes follow the coarse action: compare with a fresh evaluation of it
    size = grid.size
    rows = successor_rows(torch.arange(grid.n_nodes), size[2], size[3], banned=0)
    chosen = rows.gather(1, action.long())  # (M, G): the successor row each far node reads for each goal
    true_rows = opts.v_true.row_of(grid.n_nodes)
    v_true = opts.v_true.padded[true_rows]  # (M, G)
    # true successor values from the stored true costs: one sparse product with the same rows the learner used
    from ta_torch.learners.value_iteration import step_rows

    block = domain.blocks()[0]
    succ_rows = step_rows(domain, block.state, block.tile)
    ext = torch.cat([v_true, torch.zeros(domain.n_terminal + 1, domain.n_goals)])
    u_true = torch.zeros(grid.n_nodes, domain.n_goals)
    u_true[block.nodes] = succ_rows.csr(len(ext)) @ ext
    expected = 1.0 + u_true.gather(0, chosen)
    check = far & (v_true < 100).all(1)
    assert int(check.sum()) > 1000
    assert float((expected[check] - v_true[check]).abs().max()) < 2e-3  # converged to value iteration's tolerance


def test_airports_library_is_smaller_and_round_trips(tmp_path):
    from ta_torch.library import load_library, save_library

    library = airports_library()
    flat = learn_library(COARSE, Partition(3, 1, 2), PseudoReward(), ValueIteration())
    for kind in ("S", "L"):
        a, f = library.sets[kind].policy, flat.sets[kind].policy
        assert a.fine.shape[0] < f.succ.shape[0] and a.coarse.shape == (f.succ.shape[0], 2)
    path = tmp_path / "airports.safetensors"
    save_library(library, path)
    back = load_library(path, COARSE, AIRPORTS, PseudoReward(), ValueIteration().describe())
    local = random_states("L", 5000, seed=9)
    goal = torch.randint(0, 6, (len(local),), generator=torch.Generator().manual_seed(5))
    assert torch.equal(back.sets["L"].greedy_actions(local, goal), library.sets["L"].greedy_actions(local, goal))
    assert torch.equal(back.sets["L"].true_costs_all_goals(local), library.sets["L"].true_costs_all_goals(local))
    with pytest.raises(Exception, match="does not match this run: partition"):
        load_library(path, COARSE, Partition(3, 1, 2), PseudoReward(), ValueIteration().describe())


@pytest.mark.parametrize("read_first", [False, True])
def test_merged_tables_act_and_cost_as_each_sets_own_tables(read_first):
    """On a track of straights and turns, the executor reads both sets' tables in one gather each
    (``MergedTables``): the same actions and true costs, bit for bit, as each set's own tables, whether the tables
    were read into the merged buffers (``OptionLibrary.read``) or copied there after."""
    from ta_torch.executor import OptionExecutor
    from ta_torch.frames import TrackFrames
    from ta_torch.merged import MergedTables
    from ta_torch.option_learning import random_library
    from ta_torch.track import standard_track

    library = random_library(GridSpacing(dx=0.25, dy=0.25), Partition(3, 2, 1), torch.Generator().manual_seed(5))
    track = standard_track("m2")
    if read_first:
        library.read()
    merged = OptionExecutor(library, TrackFrames(track))
    assert merged.merged is not None and MergedTables.supports(library.sets)
    plain = OptionExecutor(library, TrackFrames(track))
    plain.merged = None
    gen = torch.Generator().manual_seed(6)
    tile = torch.randint(0, track.n_tiles, (5000,), generator=gen)
    kinds = ["L" if turn else "S" for turn in merged.kind_of_tile[tile].tolist()]
    local = torch.stack([random_states(k, 1, seed=i)[0] for i, k in enumerate(kinds)])
    local[::3, 3] = 0.0  # stopped cars: crash_ahead at work
    state = TrackFrames(track).to_world(local, tile)
    goal = torch.randint(0, 6, (len(tile),), generator=gen)
    assert torch.equal(merged.act(state, tile, goal), plain.act(state, tile, goal))
    assert torch.equal(merged.true_costs(state, tile), plain.true_costs(state, tile))
    part = library.merged().part("succ")  # the sets' tables are views of the merged buffer
    assert library.sets["L"].policy.succ.padded.untyped_storage().data_ptr() == part.untyped_storage().data_ptr()


@pytest.mark.parametrize("merged", [True, False])
def test_executor_step_is_sim_step_of_act(merged):
    """``OptionExecutor.step`` (stopped cars' look-ahead only where a chosen straight-on crashed) gives the states,
    tiles and flags of ``sim.step(state, tile, act(state, tile, goal))``, bit for bit, for cars of both tile types,
    a third of them stopped and some of those facing a wall: the path that chooses again is taken."""
    from ta_torch.executor import OptionExecutor
    from ta_torch.frames import TrackFrames, recode_action
    from ta_torch.option_learning import random_library
    from ta_torch.sim import STRAIGHT_ON
    from ta_torch.track import standard_track

    library = random_library(GridSpacing(dx=0.25, dy=0.25), Partition(3, 2, 1), torch.Generator().manual_seed(5))
    track = standard_track("m2")
    executor = OptionExecutor(library, TrackFrames(track))
    if not merged:
        executor.merged = None
    gen = torch.Generator().manual_seed(7)
    tile = torch.randint(0, track.n_tiles, (4000,), generator=gen)
    kinds = ["L" if turn else "S" for turn in executor.kind_of_tile[tile].tolist()]
    local = torch.stack([random_states(k, 1, seed=100 + i)[0] for i, k in enumerate(kinds)])
    local[::3, 3] = 0.0
    state = TrackFrames(track).to_world(local, tile)
    goal = torch.randint(0, 6, (len(tile),), generator=gen)
    want = executor.sim.step(state, tile, executor.act(state, tile, goal))
    got = executor.step(state, tile, goal)
    for name, a, b in zip(want._fields, got, want):
        assert torch.equal(a, b), name
    # the choice made again: stopped cars whose straight-on, taken as safe, crashed
    careless = executor.sim.step(state, tile, recode_action(
        greedy(executor.action_costs(local, tile, goal), local[:, 3]), executor.frames.mirror(tile)))
    chose_straight = greedy(executor.action_costs(local, tile, goal), local[:, 3]) == STRAIGHT_ON
    assert int((chose_straight & (local[:, 3] == 0) & careless.crashed).sum()) > 0


def test_successor_action_rows_match_every_nodes_successors():
    """``successor_action_rows`` (the held nodes' successors only) gives what every node's successors, the nodes not
    held set to the banned node, give: the cap row where the table holds no successor."""
    from ta_torch.learners.value_iteration import successor_rows
    from ta_torch.option_learning import random_library
    from ta_torch.option_tables import successor_action_rows

    library = random_library(GridSpacing(dx=0.25, dy=0.25), Partition(3, 2, 1), torch.Generator().manual_seed(5))
    for kind in ("S", "L"):
        grid, table = library.sets[kind].grid, library.sets[kind].policy.succ
        rows = table.row_of(grid.n_nodes + 1)
        succ = successor_rows(torch.arange(grid.n_nodes), grid.size[2], grid.size[3], banned=grid.n_nodes)
        held = torch.zeros(grid.n_nodes, dtype=torch.bool)
        held[table.nodes] = True
        succ[~held] = grid.n_nodes
        assert torch.equal(successor_action_rows(grid, table), rows[succ])
        assert torch.equal(successor_action_rows(grid, table, offset=7), rows[succ] + 7)


def test_flat_action_index_is_int32_only_where_every_position_fits():
    """The executor gathers successor values at int32 positions where the table's every flat position fits in one
    (half the bytes), and at int64 ones beyond: the same positions either way."""
    from ta_torch.option_tables import flat_action_index

    rows = torch.tensor([[0, 3, 9], [9, 1, 2]])
    small = flat_action_index(rows, 10, 100)
    assert small.dtype == torch.int32 and torch.equal(small.long(), rows * 100)
    limit = torch.iinfo(torch.int32).max
    assert flat_action_index(rows, 10, limit // 10).dtype == torch.int32
    large = flat_action_index(rows, 10, limit // 10 + 1)  # the last position would not fit
    assert large.dtype == torch.long and torch.equal(large, rows * (limit // 10 + 1))
