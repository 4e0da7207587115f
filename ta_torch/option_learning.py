"""Learning an option library (``learn_library``): both option sets by a low-level learner, the airports hierarchy
by value iteration (coarse options far from the exit, fine ones near it: ``option_tables.AirportsPolicy``); and a
random library of the right shapes (``random_library``) for plumbing, tests and benchmarks."""

from __future__ import annotations

import time

import torch

from ta_torch.checkpoint import Checkpoint
from ta_torch.domain import GridSpacing, OptionDomain, live_nodes, progress
from ta_torch.errors import ConfigError
from ta_torch.grid import UniformGrid
from ta_torch.learners.actions import DEFAULT_CAP, greedy
from ta_torch.learners.result import Logger, no_log
from ta_torch.learners.value_iteration import BANNED, FixedActions, goal_free_values, successor_rows, value_iteration
from ta_torch.option_tables import ActionPolicy, AirportsPolicy, SuccessorPolicy, Table
from ta_torch.options import TILE_KINDS, OptionLibrary, OptionSet
from ta_torch.partition import Airports, Partition, PseudoReward
from ta_torch.sim import N_ACTIONS
from ta_torch.threads import map_workers, single_threaded_ops


def band_positions(grid: UniformGrid, is_turn: bool, band: float) -> torch.Tensor:
    """``(M,)`` bool: the nodes at positions within ``band`` metres of the exit edge, measured along the tile (x for a
    straight; for a turn the arc at the middle radius, 1.5 m, from the node's angle to the exit)."""
    nodes = grid.node_coords()
    along = progress(nodes, is_turn)
    to_exit = 1.0 - along if not is_turn else (torch.pi / 2 - along) * 1.5
    return to_exit <= band + 1e-9


def coarse_actions(grid: UniformGrid, succ: torch.Tensor, live: torch.Tensor, chunk: int = 8192) -> torch.Tensor:
    """``(M, G_c)`` uint8: the greedy action of each coarse option at every node, the way execution picks it at a node
    (``learners.actions.greedy`` on its action costs, never staying stopped)."""
    m, g = succ.shape
    rows = successor_rows(torch.arange(m), grid.size[2], grid.size[3], banned=m)
    ext = torch.cat([succ, torch.full((1, g), BANNED)])
    speed = grid.node_coords()[:, 3]
    out = torch.zeros(m, g, dtype=torch.uint8)
    for start in range(0, m, chunk):  # a loop over chunks of nodes (memory), batched within
        r = rows[start:start + chunk]
        q = ext.index_select(0, r.reshape(-1)).add_(1.0).clamp_(max=DEFAULT_CAP)
        q = q.view(len(r), N_ACTIONS, g).permute(0, 2, 1)
        out[start:start + chunk] = greedy(q.reshape(-1, N_ACTIONS), speed[start:start + chunk].repeat_interleave(g)
                                          ).view(len(r), g).to(torch.uint8)
    return out


def _learn_airports(domain: OptionDomain, partition: Airports, pseudo: PseudoReward, learner, log, checkpoint):
    """An airports option set (``option_tables``): the coarse options by value iteration over the whole
    tile, then the fine options over the band, following their coarse options beyond it (their values there are
    those of the coarse option's actions, so the fine options' values and true costs are those of the policy they
    run)."""
    if not hasattr(learner, "sweep_args"):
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
    ``workers`` > 1 learns the two sets side by side (each on one thread: ``threads.single_threaded_ops``);
    their CPU seconds are each thread's own, so ``stats["cpu_s"]`` is the same either way.
    """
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


__all__ = ["band_positions", "coarse_actions", "learn_library", "random_library"]
