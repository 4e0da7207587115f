"""Low-level learners on small domains: Bellman consistency, true costs, greedy laps that replay."""

from __future__ import annotations

import pytest
import torch
from reference_sim import replay_trajectory

from ta_torch.domain import ACTIONS, GridSpacing, OptionDomain, TrackDomain, stall_mask
from ta_torch.evaluate import FlatController, drive
from ta_torch.grid import interpolate
from ta_torch.learners.actions import DEFAULT_CAP, node_stall_mask
from ta_torch.learners.settings import QLearning, ValueIteration
from ta_torch.partition import Partition, PseudoReward
from ta_torch.track import make_track

COARSE = GridSpacing(dx=0.125, dy=0.125)


def _bellman_residual(domain, q: torch.Tensor) -> float:
    """max |Q(n, a) - (1 + V(landing))| over live nodes, with V = min over allowed actions of Q."""
    worst = 0.0
    v = q.masked_fill(node_stall_mask(domain), float("inf")).amin(-1)  # (G, M)
    v_ext = torch.cat([v, domain.terminal_cost.t()], 1)  # (G, M + T)
    for block in domain.blocks():
        n = len(block.nodes)
        tr = domain.step(block.state.repeat_interleave(9, 0), block.tile.repeat_interleave(9, 0), ACTIONS.repeat(n))
        target = 1.0 + interpolate(v_ext[:, :, None].float(), tr.corners)[..., 0]  # (G, n * 9)
        got = q[:, block.nodes].reshape(q.shape[0], -1)
        ok = (target < DEFAULT_CAP / 2) & ~stall_mask(block.state[:, 3]).reshape(1, -1)
        worst = max(worst, float((got - target).abs()[ok].max()))
    return worst


def test_value_iteration_flat_is_bellman_consistent_and_its_lap_replays():
    track = make_track("SSLS")
    domain = TrackDomain(track, COARSE)
    result = ValueIteration(tol=1e-4).learn(domain)
    assert _bellman_residual(domain, result.q) < 1e-2
    lap = drive(track, FlatController(domain, result.q), "flat", 300)
    assert lap.finished
    assert replay_trajectory(lap.to_json()) is None
    # the greedy lap takes about as many steps as the value at the start promises
    start = torch.tensor([track.start_state()], dtype=torch.float64)
    corners = domain.locate(start, torch.zeros(1, dtype=torch.long))
    value = float(interpolate(result.q, corners, torch.zeros(1, dtype=torch.long)).amin())
    assert abs(value - lap.steps) <= 0.15 * lap.steps


def test_value_iteration_option_true_cost_ignores_pseudo_reward():
    partition = Partition(3, 1, 1)
    domain = OptionDomain(False, COARSE, partition, PseudoReward(base=20.0, per_block=0.0, mode="constant"))
    result = ValueIteration(tol=1e-4).learn(domain, true_values=True)
    assert _bellman_residual(domain, result.q) < 1e-2
    live = domain.live
    v = result.q[:, live].masked_fill(node_stall_mask(domain)[:, live], float("inf")).amin(-1)
    # true cost <= policy cost, and they agree where the goal's cell is reached (no pseudo-cost paid)
    assert bool((result.v_true[:, live] <= v + 1e-3).all())
    assert float((v - result.v_true[:, live]).abs().min()) < 1e-3
    # every goal pays the pseudo-cost from somewhere, so some values differ by it
    assert float((v - result.v_true[:, live]).max()) > 10.0


def test_qlearning_learns_a_track_that_replays():
    track = make_track("SS")
    domain = TrackDomain(track, COARSE)
    result = QLearning(n_cars=2048, n_steps=1000, seed=1).learn(domain)
    lap = drive(track, FlatController(domain, result.q), "flat", 200)
    assert lap.finished and lap.steps <= 20  # 2 m at up to 0.4 m per step from standstill: 7 at best
    assert replay_trajectory(lap.to_json()) is None


def test_qlearning_is_deterministic_given_its_seed():
    domain = OptionDomain(False, GridSpacing(dx=0.25, dy=0.25), Partition(2, 1, 1), PseudoReward())
    a = QLearning(n_cars=256, n_steps=50, seed=3).learn(domain, true_values=True)
    b = QLearning(n_cars=256, n_steps=50, seed=3).learn(domain, true_values=True)
    assert torch.equal(a.q, b.q) and torch.equal(a.v_true, b.v_true)


class _Crowded(TrackDomain):
    """Every car (re)starts at the start state: thousands of simultaneous TD errors on the same entries."""

    def sample(self, n, generator, tile=None):
        return self.start(n)


def test_qlearning_crowded_updates_stay_bounded_and_learn():
    # a plain sum of 1024 cars' TD errors per entry (index_add_) overshoots by ~1024x and diverges to NaN
    track = make_track("SS")
    domain = _Crowded(track, COARSE)
    result = QLearning(n_cars=1024, n_steps=150, steps_per_tile=0, alpha=1.0, epsilon_start=0.3, seed=2).learn(domain)
    assert bool(torch.isfinite(result.q).all())
    assert float(result.q.min()) >= 0.0 and float(result.q.max()) <= DEFAULT_CAP
    lap = drive(track, FlatController(domain, result.q), "flat", 200)
    assert lap.finished and lap.steps <= 12  # 2 m from standstill: 7 steps at best
    assert replay_trajectory(lap.to_json()) is None
    # the value at the start promises about what the lap takes (not a blown-up or collapsed estimate)
    start, tile = domain.start(1)
    value = float(interpolate(result.q, domain.locate(start, tile), tile).amin())
    assert abs(value - lap.steps) <= 2.0


def test_qlearning_curriculum_learns_a_longer_track_that_replays():
    # the backward curriculum over tiles (the finish first) with the default reduction, on a track with turns
    track = make_track("SSLSRS")
    domain = TrackDomain(track, COARSE)
    result = QLearning(n_cars=1024, steps_per_tile=60, n_steps=60, seed=0).learn(domain)
    lap = drive(track, FlatController(domain, result.q), "flat", 300)
    assert lap.finished
    assert replay_trajectory(lap.to_json()) is None
    vi = drive(track, FlatController(domain, ValueIteration().learn(domain).q), "flat", 300)
    assert lap.steps <= 1.3 * vi.steps


@pytest.mark.parametrize(("key", "value", "message"), [
    ("steps_per_tile", -1, r"low_level\.steps_per_tile must be an integer >= 0; got -1"),
    ("window", 0, r"low_level\.window must be a positive integer \(1, 2, \.\.\.\); got 0"),
    ("refresh", 1.5, r"low_level\.refresh must be in \[0, 1\]; got 1.5"),
    ("start_share", -0.1, r"low_level\.start_share must be in \[0, 1\]; got -0.1"),
    ("starts", "grid", r"low_level\.starts must be one of jitter, nodes; got 'grid'"),
    ("bootstrap", "values", r"low_level\.bootstrap must be one of actions, nodes; got 'values'"),
    ("sweeps", 0, r"low_level\.sweeps must be > 0; got 0"),
    ("shuffle", 2.0, r"low_level\.shuffle must be in \[0, 1\]; got 2.0"),
    ("options", {"sweeps": -1}, r"low_level\.options\.sweeps must be > 0; got -1"),
    ("options", {"alpha": 0}, r"low_level\.options\.alpha must be in \(0, 1\]; got 0"),
    ("options", {"sweep": 3}, r"low_level\.options\.sweep is not a Q-learning setting; the settings are n_cars, "),
])
def test_qlearning_curriculum_keys_are_validated(key, value, message):
    with pytest.raises(ValueError, match=message):
        QLearning(**{key: value})


def test_qlearning_options_replace_the_flat_settings_for_option_domains_only():
    learner = QLearning(alpha=0.3, options={"alpha": 1.0, "starts": "nodes"})
    assert learner.settings(for_options=False)["alpha"] == 0.3
    assert learner.settings(for_options=True) == {**learner.settings(for_options=False), "alpha": 1.0,
                                                  "starts": "nodes"}
    assert learner.describe()["options"] == {"alpha": 1.0, "starts": "nodes"}  # part of the library's name


# --- value iteration through successor values: the same numbers as one sparse row per node and action ----------


@pytest.mark.parametrize("case", ["straight", "turn", "track"])
def test_value_iteration_equals_the_format_2_reference_bit_for_bit(case):
    """One sparse row per node (its successor state) and the minimum taken in two steps of three give exactly the
    action costs and true costs of one row per node and action and ``torch.min`` over the 9 (``reference_vi``):
    on a straight and a turn with several goals, and on a track with a right turn (mirrored frame) whose stopped
    cars off the track are capped."""
    from reference_vi import value_iteration as reference

    from ta_torch.learners.value_iteration import value_iteration

    if case == "track":
        domain, true_values = TrackDomain(make_track("SSLSR", closed=False), GridSpacing(dx=0.1, dy=0.1)), False
    else:
        domain = OptionDomain(case == "turn", COARSE, Partition(3, 2, 2), PseudoReward())
        true_values = True
    new = value_iteration(domain, true_values=true_values, stops_first=False, alternate=False)  # format 2's order
    old = reference(domain, true_values=true_values)
    assert new.stats["sweeps"] == old.stats["sweeps"] and new.stats["capped_nodes"] == old.stats["capped_nodes"]
    if case == "track":
        assert old.stats["capped_nodes"] > 0
    assert torch.equal(new.q, old.q)
    if true_values:
        assert torch.equal(new.v_true, old.v_true)


@pytest.mark.parametrize(("case", "alternate"), [("straight", False), ("turn", False), ("track", False),
                                                 ("straight", True)])
def test_value_iteration_sweep_orders_settle_at_the_same_values(case, alternate):
    """Gauss-Seidel within positions (the default), with or without alternating directions, reaches format 2's fixed
    point: the same values to within the tolerance's order, the same capped nodes."""
    from reference_vi import value_iteration as reference

    from ta_torch.learners.value_iteration import value_iteration

    if case == "track":
        domain, true_values = TrackDomain(make_track("SSLSR", closed=False), GridSpacing(dx=0.1, dy=0.1)), False
    else:
        domain, true_values = OptionDomain(case == "turn", COARSE, Partition(3, 2, 2), PseudoReward()), True
    new = value_iteration(domain, true_values=true_values, alternate=alternate)
    old = reference(domain, true_values=true_values)
    if not alternate:
        assert new.stats["sweeps"] <= old.stats["sweeps"]
    assert new.stats["capped_nodes"] == old.stats["capped_nodes"]
    assert float((new.q - old.q).abs().max()) < 0.01
    if true_values:
        assert float((new.v_true - old.v_true).abs().max()) < 0.01


def test_stopped_nodes_first_needs_fewer_sweeps_on_the_spec_grid():
    """On the SPEC grid a U-turn is a chain of stops, each a sweep in a synchronous update: stopped nodes first
    settles a straight option set's values in at most 70% of the sweeps (here 17 of
    32; alternating directions alone takes 34)."""
    from ta_torch.learners.value_iteration import value_iteration

    domain = OptionDomain(False, GridSpacing(), Partition(3, 2, 2), PseudoReward())
    new = value_iteration(domain, true_values=True)
    old = value_iteration(domain, true_values=True, stops_first=False, alternate=False)
    assert new.stats["sweeps"] <= 0.7 * old.stats["sweeps"]
    assert float((new.successor - old.successor).abs().max()) < 0.01


@pytest.mark.parametrize("mirrored", [False, True])
def test_stopped_backups_are_the_full_backups_of_stopped_nodes(mirrored):
    """``optimize_stopped`` gives a position's stopped nodes bit for bit what ``optimize`` gives them, policy and
    true costs, in both frames."""
    import ta_torch.learners.vi_sweep as sweep

    gen = torch.Generator().manual_seed(3)
    p, h, s, g = 3, 8, 4, 5
    u = (torch.rand(p, h, s, 2 * g, generator=gen) * 20).round() / 4  # quarter steps: many exact ties
    full = sweep.optimize(u, g, sweep.Speeds(s), True, mirrored)
    stopped = sweep.optimize_stopped(u[:, :, 1], g, True, mirrored)
    assert torch.equal(stopped, full[:, :, 0])


def test_the_crash_rows_a_chunk_finds_are_the_moves_that_crash():
    """A chunk's crash rows (which read the stopped node of their own position and heading) are exactly the nodes
    at a non-zero speed whose move crashes in the simulator."""
    import importlib

    from ta_torch.sim import option_step

    vi = importlib.import_module("ta_torch.learners.value_iteration")
    sweep = importlib.import_module("ta_torch.learners.vi_sweep")
    domain = OptionDomain(True, COARSE, Partition(2, 1, 1), PseudoReward())
    block = domain.blocks()[0]
    n_h, n_s = vi.grid_shape(domain)
    rows = vi.step_rows(domain, block.state, block.tile)
    where = torch.full((domain.n_nodes,), -1, dtype=torch.long)
    where[block.nodes] = torch.arange(len(block.nodes))
    chunk = sweep.Chunk(block.nodes, rows, where, n_h * n_s, domain.n_nodes + domain.n_terminal + 1, 1, None, False,
                        n_h, n_s, False)
    found = torch.cat([gr.rows[gr.crash_rows] for gr in chunk.groups]).sort().values
    keep = torch.full((len(block.nodes),), vi.KEEP, dtype=torch.long)
    crashed = option_step(block.state, keep, True).crashed & (block.state[:, 3] > 0)
    assert len(found) > 0
    assert torch.equal(found, block.nodes[crashed].sort().values)


def test_successor_values_give_the_action_costs():
    """``q[g, n, a] = min(1 + U[row(n, a), g], cap)``: the successor table holds what the action costs held."""
    from ta_torch.learners.vi_sweep import BANNED, successor_rows

    domain = OptionDomain(True, COARSE, Partition(2, 1, 1), PseudoReward())
    result = ValueIteration().learn(domain, true_values=True)
    size = domain.grid.size
    rows = successor_rows(torch.arange(domain.n_nodes), size[2], size[3], banned=domain.n_nodes)
    u = torch.cat([result.successor, torch.full((1, domain.n_goals), BANNED)])
    q = (u[rows] + 1.0).clamp(max=DEFAULT_CAP).permute(2, 0, 1)
    live = domain.live
    assert torch.equal(q[:, live], result.q[:, live])
    assert bool((result.q[:, stall_mask(torch.zeros(1))[0].nonzero().flatten()] >= 0).all())


def test_greedy_breaks_ties_and_masks_as_a_plain_argmin():
    """``greedy`` (min's indices, masked_fill) picks what a plain ``torch.where`` mask and ``argmin`` pick, ties,
    stopped cars and infinite costs included."""
    from ta_torch.learners.actions import ACTION_PREFERENCE, greedy

    gen = torch.Generator().manual_seed(0)
    costs = torch.randint(0, 3, (5000, 9), generator=gen).float()
    costs[costs == 2] = float("inf")
    speed = torch.randint(0, 3, (5000,), generator=gen).double() * 0.1
    crash = torch.rand(5000, generator=gen) < 0.5
    for c in (None, crash):
        plain = torch.where(stall_mask(speed, c), torch.full_like(costs, float("inf")), costs)
        assert torch.equal(greedy(costs, speed, c), (plain - ACTION_PREFERENCE).argmin(-1))
