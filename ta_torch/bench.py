"""Throughput of the batched simulator and of grid interpolation: ``python -m ta_torch.bench``.

Measures, in one run and on one machine:
1. car-steps per second of ``TrackSim.step`` on track m4 for several batch sizes, eager and (optionally)
   compiled with ``torch.compile`` (compilation and recompilation happen before timing);
2. the scalar pure-Python reference (``ta_torch.reference.step``) on the same kind of cars, and the ratio
   batched / scalar at N = 65,536;
3. interpolation queries per second: ``ta_torch.grid`` (locate + interpolate) against
   ``torch.nn.functional.grid_sample`` on the same 3-D grid and queries;
4. Algorithm 1 (the paper's abstract learner, options running on the track) on m4: car-steps per second of the
   whole learner beside the simulator's at the same number of cars, with its batched step on the compiled path
   (numba, ``ta_torch.fused``) and on its torch path (``fused.disabled``), on the run's ``--threads``
   (``--no-algorithm1`` skips it);
5. environment steps per second of the Gymnasium racecar on m4 with 1,024 cars (``--envs``): the vector
   environment (``make_vec(..., vectorization_mode="vector_entry_point")``, one batched step) against
   ``gymnasium.vector.SyncVectorEnv`` over as many single environments (``vectorization_mode="sync"``).
6. transitions per second of Q-learning's all-goal update on the straight option domain, for both TD targets
   (``bench_qlearning``; section ``qlearning``).
7. option execution (``OptionExecutor.act``: the executor Algorithm 1's cars call every step) on m4, car-steps per
   second, with option sets that store successor values (the library's form: 9 successor values read per corner)
   against the same options stored as action costs (``OptionSet.from_q``, the format-2 form), which choose the same
   actions (section ``options``).
8. value iteration (section ``vi``), CPU seconds on one thread: the straight and turn option sets of ``partition``
   (5x5x4) and the flat baseline on ``track`` (m4), with the sweeps of ``value_iteration``'s defaults (Gauss-Seidel
   within positions) against those of format 2 (chunks of 16,384 nodes, synchronous within
   one), and the largest difference of their values.
9. the HRL lap's controller (section ``controller``): CPU seconds per tile entry (one car's decision, the way
   ``HRLController`` decides in a greedy lap) at each ``controller.lookahead`` 0, 1, 2, 3 on m4, over the same entry
   states, and each as a ratio against lookahead 0 in the same run; with the library of section 4 and random
   completion values (a real library, ``--library``, gives real option runs).

Every rate is the best of a few repetitions, each lasting about ``--target-s`` seconds. Prints Markdown tables
and writes JSON (``--out``, default ``bench.json``). ``--only`` runs some sections (default: all of them).
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F

import ta_torch.fused
import ta_torch.reference
from ta_torch.abstract import AbstractDP, AbstractQLearning
from ta_torch.bench_tables import markdown
from ta_torch.domain import GridSpacing, OptionDomain, TrackDomain, live_nodes
from ta_torch.executor import OptionExecutor
from ta_torch.frames import TrackFrames
from ta_torch.grid import UniformGrid, interpolate
from ta_torch.learners.qlearning import q_learning
from ta_torch.learners.value_iteration import BANNED, successor_rows, value_iteration
from ta_torch.library import load_library_file
from ta_torch.option_learning import random_library
from ta_torch.option_tables import SuccessorPolicy, Table
from ta_torch.options import OptionLibrary, OptionSet
from ta_torch.partition import Partition, PseudoReward
from ta_torch.policy import AbstractPolicy, ControllerSettings, HRLController
from ta_torch.sim import HEADING_STEP, N_ACTIONS, N_HEADINGS, N_SPEEDS, SPEED_STEP, TrackSim
from ta_torch.threads import single_threaded_ops
from ta_torch.track import STANDARD_TRACKS, Track, standard_track

SIZES = (1, 1024, 65536, 262144)
QUICK_SIZES = (1, 1024, 16384)
RATIO_N = 65536
ENVS_N = 1024
SECTIONS = ("sim", "scalar", "interpolation", "algorithm1", "envs", "qlearning", "options", "vi", "controller")
LOOKAHEADS = (0, 1, 2, 3)  # the controller section's look-aheads (controller.lookahead), 0 first: the ratios' base
ENTRY_ALONG = 0.2  # the controller section's cars: in the first fifth of their tile, as just after a tile entry


def sample_cars(track: Track, n: int, gen: torch.Generator, along: float = 1.0) -> tuple[torch.Tensor, torch.Tensor]:
    """``n`` cars spread uniformly over the tiles of ``track``, heading roughly along it, on the lattices.

    Args:
        along: the fraction of each tile's length, from its entry edge, the cars are spread over (1: the whole tile;
            a small one puts them just inside their tile, as at a tile entry).

    Returns:
        ``(state (n, 4) float64, tile (n,) long)``.
    """
    tile = torch.randint(0, track.n_tiles, (n,), generator=gen)
    t = track.tile_table().gather(tile)
    ox, oy, c, s, mirror, is_turn = t.ox, t.oy, t.cos, t.sin, t.mirror, t.is_turn
    u = torch.rand(n, generator=gen, dtype=torch.float64) * along
    w = torch.rand(n, generator=gen, dtype=torch.float64)
    theta, radius = u * (math.pi / 2), 1.0 + w  # a turn in polar form around its centre (0, 1.5)
    turn = is_turn > 0.5
    lx = torch.where(turn, radius * torch.sin(theta), u)
    ly = torch.where(turn, 1.5 - radius * torch.cos(theta), w - 0.5) * mirror  # un-mirror a right turn
    tangent = torch.where(turn, torch.round(theta / HEADING_STEP), 0.0) * mirror
    noise = torch.randint(-3, 4, (n,), generator=gen).double()
    h_idx = track.heading_index()[tile].double() + tangent + noise
    h_idx = torch.remainder(h_idx + N_HEADINGS // 2, N_HEADINGS) - N_HEADINGS // 2
    speed = torch.randint(0, N_SPEEDS, (n,), generator=gen).double() * SPEED_STEP
    state = torch.stack([ox + c * lx - s * ly, oy + s * lx + c * ly, h_idx * HEADING_STEP, speed], dim=1)
    return state, tile


def best_rate(run: Callable[[], Any], work: float, target_s: float, repeats: int) -> float:
    """Best ``work`` per second over ``repeats`` timings of ``run``, each repeated to last about ``target_s``."""
    start = time.perf_counter()
    run()
    once = max(time.perf_counter() - start, 1e-7)
    iterations = max(1, min(100_000, int(target_s / once)))
    best = math.inf
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(iterations):
            run()
        best = min(best, (time.perf_counter() - start) / iterations)
    return work / best


def bench_sim(sizes: Sequence[int], use_compile: bool, gen: torch.Generator, target_s: float,
              repeats: int) -> dict[str, Any]:
    track = standard_track("m4")
    eager = TrackSim(track)
    compiled = TrackSim(track, compile=True) if use_compile else None
    rows, compile_s = [], 0.0
    for n in sizes:
        state, tile = sample_cars(track, n, gen)
        actions = torch.randint(0, 9, (8, n), generator=gen)  # a few action batches, cycled
        row: dict[str, Any] = {"n": n}
        for mode, sim in (("eager", eager), ("compiled", compiled)):
            if sim is None:
                row[f"{mode}_car_steps_per_s"] = None
                continue
            if mode == "compiled":  # compile (or recompile for this shape) before timing
                start = time.perf_counter()
                sim.step(state, tile, actions[0])
                compile_s += time.perf_counter() - start
            cycle = iter(range(1 << 62))

            def run(sim=sim, state=state, tile=tile, actions=actions, cycle=cycle):
                sim.step(state, tile, actions[next(cycle) % 8])

            row[f"{mode}_car_steps_per_s"] = best_rate(run, n, target_s, repeats)
        rows.append(row)
    return {"track": "m4", "tiles": STANDARD_TRACKS["m4"], "results": rows,
            "compile_s": compile_s if use_compile else None}


def bench_scalar(steps: int, gen: torch.Generator, target_s: float, repeats: int) -> dict[str, Any]:
    """The scalar reference stepping ``steps`` independent cars one by one, in plain Python."""
    track = standard_track("m4")
    ref_track = ta_torch.reference.RefTrack(track.tiles)
    state, tile = sample_cars(track, steps, gen)
    cars = [(*s, k, a) for s, k, a in zip(state.tolist(), tile.tolist(), torch.randint(0, 9, (steps,),
                                                                                          generator=gen).tolist())]

    def run():
        for x, y, heading, velocity, k, action in cars:
            ta_torch.reference.step(ref_track, x, y, heading, velocity, k, action)

    return {"steps": steps, "car_steps_per_s": best_rate(run, steps, target_s, repeats)}


def bench_interpolation(queries: int, gen: torch.Generator, target_s: float, repeats: int,
                        size: tuple[int, int, int] = (21, 21, 36), channels: int = 9) -> dict[str, Any]:
    """``ta_torch.grid`` against ``F.grid_sample`` (bilinear, align_corners=True, border) on one 3-D grid."""
    dtype = torch.float32
    grid = UniformGrid(low=(0.0, -0.5, -math.pi), spacing=(0.05, 0.05, HEADING_STEP), size=size,
                       periodic=(False, False, False))
    table = torch.randn(1, grid.n_nodes, channels, generator=gen).to(dtype)
    image = table[0].t().reshape(1, channels, *size).contiguous()  # (1, C, D, H, W)
    low = torch.tensor(grid.low, dtype=dtype)
    extent = torch.tensor([h * (n - 1) for h, n in zip(grid.spacing, size)], dtype=dtype)
    coords = low + torch.rand(queries, 3, generator=gen).to(dtype) * extent
    corners = grid.locate(coords)

    def ours():
        return interpolate(table, grid.locate(coords))[0]

    def theirs():
        normalised = (2.0 * (coords - low) / extent - 1.0).flip(-1).reshape(1, 1, 1, queries, 3)
        out = F.grid_sample(image, normalised, mode="bilinear", padding_mode="border", align_corners=True)
        return out.reshape(channels, queries).t()

    max_abs_diff = float((ours() - theirs()).abs().max())
    ours_qps = best_rate(ours, queries, target_s, repeats)
    interp_only_qps = best_rate(lambda: interpolate(table, corners), queries, target_s, repeats)
    theirs_qps = best_rate(theirs, queries, target_s, repeats)
    return {"grid": list(size), "channels": channels, "queries": queries, "dtype": "float32",
            "ta_torch_queries_per_s": ours_qps, "ta_torch_interpolate_only_queries_per_s": interp_only_qps,
            "grid_sample_queries_per_s": theirs_qps, "ratio": ours_qps / theirs_qps, "max_abs_diff": max_abs_diff}


def bench_algorithm1(n_cars: int, explore_steps: int, gen: torch.Generator, target_s: float, repeats: int,
                     library_path: Path | None = None, partition: tuple[int, int, int] = (5, 5, 4)) -> dict[str, Any]:
    """Algorithm 1 (``AbstractQLearning.learn``) on m4 with ``n_cars`` cars, and ``TrackSim.step`` alone at the same
    number of cars, in one run: car-steps per second of the learner's explore phase (over wall time), where every car
    runs options on the track at once.

    The library is the file ``library_path`` (its metadata name its partition and grid) or, by default, a random
    library of the default grid and ``partition``: the same tensors to gather, options that wander."""
    track = standard_track("m4")
    if library_path is None:
        library = random_library(GridSpacing(), Partition(*partition), gen)
        source = "random " + "x".join(map(str, partition))
    else:
        library, source = load_library_file(library_path), str(library_path)
    # its explore phase alone, for exactly explore_steps batched steps: every car running options on the track at
    # once, with the completion updates, entry records and restarts of the learner (min_entries is never met and
    # the sweep runs no option)
    learner = AbstractQLearning(n_cars=n_cars, explore_cars=n_cars, explore_steps=explore_steps, min_entries=10**9,
                                sweep_options=0, lap_steps=0, seed=0, threads=None)  # the run's --threads

    def rate(repeats=repeats) -> tuple[float, dict]:
        best, stats = 0.0, {}
        for _ in range(repeats):
            start = time.perf_counter()
            stats = learner.learn(track, library).stats
            best = max(best, stats["car_steps"] / (time.perf_counter() - start))
        return best, stats

    ta_torch.fused.warm_up()
    best, stats = rate()
    # the same learner on its torch path: the same tables, bit for bit (tests/test_fused.py)
    with ta_torch.fused.disabled():
        torch_rate, _ = rate()
    state, tile = sample_cars(track, n_cars, gen)
    actions = torch.randint(0, 9, (8, n_cars), generator=gen)
    sim, cycle = TrackSim(track), iter(range(1 << 62))
    sim_rate = best_rate(lambda: sim.step(state, tile, actions[next(cycle) % 8]), n_cars, target_s, repeats)
    return {"track": "m4", "n": n_cars, "library": source, "car_steps": stats["car_steps"],
            "compiled": ta_torch.fused.available(), "threads": torch.get_num_threads(),
            "algorithm1_car_steps_per_s": best, "algorithm1_torch_car_steps_per_s": torch_rate,
            "sim_car_steps_per_s": sim_rate, "ratio": best / sim_rate, "compiled_over_torch": best / torch_rate}


def bench_envs(n: int, gen: torch.Generator, target_s: float, repeats: int) -> dict[str, Any]:
    """``n`` cars on m4 with random actions (autoreset on): the vector environment against ``SyncVectorEnv``."""
    import gymnasium as gym

    from ta_torch.envs import RACECAR_ID

    actions = torch.randint(0, 9, (8, n), generator=gen).numpy()
    rates = {}
    for mode in ("vector_entry_point", "sync"):
        env = gym.make_vec(RACECAR_ID, num_envs=n, vectorization_mode=mode, track="m4")
        env.reset(seed=0)
        cycle = iter(range(1 << 62))

        def run(env=env, cycle=cycle):
            env.step(actions[next(cycle) % 8])

        rates[mode] = best_rate(run, n, target_s, repeats if mode != "sync" else min(repeats, 3))
        env.close()
    return {"track": "m4", "n": n, "observation": "local", "vector_env_steps_per_s": rates["vector_entry_point"],
            "sync_vector_env_steps_per_s": rates["sync"], "ratio": rates["vector_entry_point"] / rates["sync"]}


def bench_qlearning(steps: int, quick: bool, seed: int) -> dict[str, Any]:
    """Q-learning's all-goal update on the straight option domain (every transition updates all G goals),
    transitions per second of the batched learning loop, for both TD targets: ``bootstrap="nodes"`` with the
    option library's exploring starts (``conf/low_level/qlearning.yaml``, ``options``) and ``bootstrap="actions"``
    with the flat baseline's jittered starts. The default is the 5x5x4 partition (100 goals) on the SPEC grid;
    ``quick``: 2x2x1 on a 0.25 m grid."""
    spacing, partition = (GridSpacing(dx=0.25, dy=0.25), Partition(2, 2, 1)) if quick else (GridSpacing(),
                                                                                          Partition(5, 5, 4))
    domain = OptionDomain(False, spacing, partition, PseudoReward())
    n_cars = 4096
    settings = {
        "nodes": {"starts": "nodes", "rollout_len": 1, "alpha": 1.0, "bootstrap": "nodes"},
        "actions": {"starts": "jitter", "bootstrap": "actions"},
    }
    rows = []
    for name, kw in settings.items():
        rates = []

        def log(tag, value, step, rates=rates):
            if tag == "perf/updates_per_s":
                rates.append(value)

        if name == "nodes":  # about ``steps`` batched steps of starts
            kw = {**kw, "sweeps": steps * n_cars / (domain.n_nodes * N_ACTIONS)}
        else:
            kw = {**kw, "steps_per_tile": 0, "n_steps": max(1, steps // 10)}  # some 30x slower: fewer steps
        result = q_learning(domain, n_cars=n_cars, true_values=True, seed=seed, log=log, log_every=1, **kw)
        rows.append({"bootstrap": name, "starts": kw["starts"], "goals": domain.n_goals, "n_cars": n_cars,
                     "steps": result.stats["updates"] // n_cars, "transitions_per_s": rates[-1]})
    return {"domain": f"straight option domain, {partition.name}, grid {spacing.dx} m", "results": rows}


def bench_vi(partition: tuple[int, int, int], track_name: str, spacing=None) -> dict[str, Any]:
    """Value iteration's two sweep orders on the option sets of ``partition`` and the flat baseline on ``track_name``:
    CPU seconds (this thread), sweeps, their ratio, and how far apart the values they settle at are (``spacing``: a
    ``GridSpacing``, the SPEC's by default)."""
    spacing = spacing or GridSpacing()
    domains = [(f"options {kind}, {'x'.join(map(str, partition))}",
                OptionDomain(kind == "L", spacing, Partition(*partition), PseudoReward()), True) for kind in "SL"]
    domains.append((f"flat, {track_name}", TrackDomain(standard_track(track_name), spacing), False))
    rows = []
    with single_threaded_ops():
        for name, domain, true_values in domains:
            row: dict[str, Any] = {"domain": name}
            results = {}
            for scheme, flags in (("default", {}), ("format2", {"stops_first": False, "alternate": False})):
                start = time.thread_time()
                results[scheme] = value_iteration(domain, true_values=true_values, **flags)
                row[f"{scheme}_cpu_s"] = time.thread_time() - start
                row[f"{scheme}_sweeps"] = results[scheme].stats["sweeps"]
            row["ratio"] = row["format2_cpu_s"] / row["default_cpu_s"]
            row["max_abs_diff"] = float((results["default"].successor - results["format2"].successor).abs().max())
            rows.append(row)
    return {"results": rows}


def bench_options(n: int, goals: int, gen: torch.Generator, target_s: float, repeats: int) -> dict[str, Any]:
    """``OptionExecutor.act`` of ``n`` cars spread over m4 following random options, on random successor values at the
    SPEC grid's live nodes, against the same options as action costs."""
    spacing = GridSpacing()
    partition = Partition(goals, 1, 1)
    compact, full = {}, {}
    for kind in ("S", "L"):
        grid = spacing.tile_grid(kind == "L")
        live = live_nodes(grid, kind == "L")
        succ = torch.rand(len(live), goals, generator=gen) * 50
        true = torch.rand(len(live), goals, generator=gen) * 50
        compact[kind] = OptionSet(kind, grid, SuccessorPolicy(grid, Table(live, succ, (goals,))),
                                  Table(live, true, (goals,)))
        # the same options as action costs at every node (what format 2 stored)
        full_succ = torch.full((grid.n_nodes, goals), 1e4)
        full_succ[live] = succ
        rows = successor_rows(torch.arange(grid.n_nodes), grid.size[2], grid.size[3], banned=grid.n_nodes)
        ext = torch.cat([full_succ, torch.full((1, goals), BANNED)])
        action_costs = ext[rows].add_(1.0).clamp_(max=1e4).permute(2, 0, 1)
        dead = torch.ones(grid.n_nodes, dtype=torch.bool)
        dead[live] = False
        action_costs[:, dead] = 1e4
        full_true = torch.full((goals, grid.n_nodes), 1e4)
        full_true[:, live] = true.t()
        full[kind] = OptionSet.from_q(kind, action_costs, full_true, grid)
    track = standard_track("m4")
    frames = TrackFrames(track)
    state, tile = sample_cars(track, n, gen)
    goal = torch.randint(0, goals, (n,), generator=gen)
    out: dict[str, Any] = {"n": n, "goals": goals}
    actions = {}
    for name, sets in (("successor", compact), ("action_costs", full)):
        library = OptionLibrary(spacing, partition, PseudoReward(), {"name": "random"}, sets)
        executor = OptionExecutor(library, frames)
        actions[name] = executor.act(state, tile, goal)
        out[f"{name}_car_steps_per_s"] = best_rate(lambda ex=executor: ex.act(state, tile, goal), n, target_s, repeats)
    out["same_actions"] = bool(torch.equal(actions["successor"], actions["action_costs"]))
    out["ratio"] = out["successor_car_steps_per_s"] / out["action_costs_car_steps_per_s"]
    return out


def bench_controller(decisions: int, gen: torch.Generator, repeats: int, library_path: Path | None = None,
                     partition: tuple[int, int, int] = (5, 5, 4), track_name: str = "m4",
                     lookaheads: Sequence[int] = LOOKAHEADS) -> dict[str, Any]:
    """The HRL lap's controller (``HRLController``) deciding at tile entries of ``track_name``, one car at a time as in
    a greedy lap, at each look-ahead of ``lookaheads``: process CPU seconds per decision (the best of ``repeats``
    passes over the same ``decisions`` entry states, the look-aheads taking turns within a pass), and each as a
    ratio against the first look-ahead's.

    The options are those of the library file ``library_path`` or, by default, a random library of the default grid
    and ``partition`` (``random_library``: options that wander); the completion values are random, falling along the
    track. Every other controller setting is ``ControllerSettings``' default, the option step limit and failure cost
    the DP's. A decision is one ``act`` of a controller just reset at the car's state: the choice, with its
    look-ahead, and one step of the chosen option."""
    track = standard_track(track_name)
    if library_path is None:
        library = random_library(GridSpacing(), Partition(*partition), gen)
        source = "random " + "x".join(map(str, partition))
    else:
        library, source = load_library_file(library_path), str(library_path)
    ta_torch.fused.warm_up()
    executor = OptionExecutor(library, TrackFrames(track))
    n_tiles, n_cells = track.n_tiles, library.partition.n_cells
    to_go = (n_tiles - 1 - torch.arange(n_tiles, dtype=torch.float32))[:, None, None]  # tiles after k
    completion = (to_go + torch.rand(n_tiles, n_cells, n_cells, generator=gen)) * 20.0  # about 20 steps a tile
    policy, dp = AbstractPolicy(completion, executor), AbstractDP()
    controllers = {depth: HRLController(policy, dp.option_step_limit, replace(ControllerSettings(), lookahead=depth),
                                        dp.failure_cost) for depth in lookaheads}
    state, tile = sample_cars(track, decisions, gen, along=ENTRY_ALONG)
    cars = [(state[d:d + 1], tile[d:d + 1]) for d in range(decisions)]

    def decide(ctl: HRLController, car: tuple[torch.Tensor, torch.Tensor]) -> None:
        ctl.reset(*car)
        ctl.act(*car)

    for ctl in controllers.values():  # first calls (lazy tables, allocations) before timing
        decide(ctl, cars[0])
    best = dict.fromkeys(lookaheads, math.inf)
    for _ in range(repeats):
        for depth, ctl in controllers.items():
            start = time.process_time()
            for car in cars:
                decide(ctl, car)
            best[depth] = min(best[depth], (time.process_time() - start) / decisions)
    base = best[lookaheads[0]]
    rows = [{"lookahead": depth, "cpu_s_per_decision": best[depth],
             "ratio": best[depth] / base if base > 0 else None} for depth in lookaheads]
    return {"track": track_name, "library": source, "decisions": decisions, "repeats": repeats,
            "threads": torch.get_num_threads(), "compiled": ta_torch.fused.available(), "results": rows}


def ratios(sim: dict[str, Any], scalar: dict[str, Any]) -> dict[str, Any]:
    """Batched / scalar car-steps per second at N = 65,536 (or the largest N measured when it was not)."""
    rows = {row["n"]: row for row in sim["results"]}
    n = RATIO_N if RATIO_N in rows else max(rows)
    out: dict[str, Any] = {"n": n}
    for mode in ("eager", "compiled"):
        rate = rows[n][f"{mode}_car_steps_per_s"]
        out[mode] = None if rate is None else rate / scalar["car_steps_per_s"]
    return out


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m ta_torch.bench", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("bench.json"), help="JSON output file")
    parser.add_argument("--quick", action="store_true", help="smaller sizes and shorter timings")
    parser.add_argument("--compile", action=argparse.BooleanOptionalAction, default=True,
                        help="also time TrackSim(compile=True)")
    parser.add_argument("--sizes", type=lambda s: [int(v) for v in s.split(",")], default=None,
                        help=f"comma-separated batch sizes (default {','.join(map(str, SIZES))})")
    parser.add_argument("--scalar-steps", type=int, default=None, help="steps of the scalar loop (default 3000)")
    parser.add_argument("--queries", type=int, default=None, help="interpolation queries (default 65536)")
    parser.add_argument("--target-s", type=float, default=None, help="seconds per timing (default 0.2)")
    parser.add_argument("--envs", type=int, default=None, help=f"cars of the environment section (default {ENVS_N})")
    parser.add_argument("--only", type=lambda s: s.split(","), default=list(SECTIONS),
                        help=f"comma-separated sections to run, of {','.join(SECTIONS)} (default: all)")
    parser.add_argument("--ql-steps", type=int, default=None,
                        help="batched steps of the Q-learning rows (default 200)")
    parser.add_argument("--option-cars", type=int, default=None, help="cars of the option benchmark (default 65536)")
    parser.add_argument("--option-goals", type=int, default=25,
                        help="options per tile type in the option benchmark (default %(default)s; its action-cost "
                             "copy takes goals x 15 MB)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=None, help="torch.set_num_threads (default: torch's own)")
    parser.add_argument("--algorithm1", action=argparse.BooleanOptionalAction, default=True,
                        help="time Algorithm 1 on m4 when --only names it (default on; "
                             "--no-algorithm1 drops it from the sections)")
    parser.add_argument("--a1-cars", type=int, default=None, help="Algorithm 1's cars (default 8192)")
    parser.add_argument("--a1-steps", type=int, default=None, help="Algorithm 1's explore steps (default 200)")
    parser.add_argument("--library", type=Path, default=None,
                        help="an option library file for Algorithm 1 and the controller rows (default: a random 5x5x4 "
                             "library)")
    parser.add_argument("--decisions", type=int, default=None,
                        help="tile entries the controller rows decide at, per look-ahead (default 16)")
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    args = parse_args(argv)
    unknown = [name for name in args.only if name not in SECTIONS]
    if unknown:
        raise SystemExit(f"python -m ta_torch.bench: --only: unknown section {unknown[0]!r}; use {','.join(SECTIONS)}")
    if args.decisions is not None and args.decisions < 1:
        raise SystemExit(f"python -m ta_torch.bench: --decisions must be 1 or more tile entries; got {args.decisions}")
    if not args.algorithm1:  # --no-algorithm1: every section asked for but Algorithm 1's
        args.only = [name for name in args.only if name != "algorithm1"]
    if args.threads:
        torch.set_num_threads(args.threads)
    sizes = args.sizes or (QUICK_SIZES if args.quick else SIZES)
    target_s = args.target_s if args.target_s is not None else (0.05 if args.quick else 0.2)
    repeats = 2 if args.quick else 5
    scalar_steps = args.scalar_steps or (1000 if args.quick else 3000)
    queries = args.queries or (16384 if args.quick else 65536)
    gen = torch.Generator().manual_seed(args.seed)
    results: dict[str, Any] = {
        "meta": {"torch": torch.__version__, "python": platform.python_version(), "device": "cpu",
                 "threads": torch.get_num_threads(), "quick": args.quick, "compile": args.compile,
                 "seed": args.seed, "target_s": target_s, "repeats": repeats, "sections": list(args.only)},
    }
    if "sim" in args.only:
        results["sim"] = bench_sim(sizes, args.compile, gen, target_s, repeats)
    if "scalar" in args.only:
        results["scalar"] = bench_scalar(scalar_steps, gen, target_s, repeats)
    if "sim" in results and "scalar" in results:
        results["ratio"] = ratios(results["sim"], results["scalar"])
    if "interpolation" in args.only:
        results["interpolation"] = bench_interpolation(queries, gen, target_s, repeats)
    if "algorithm1" in args.only:
        cars = args.a1_cars or (1024 if args.quick else 8192)
        steps = args.a1_steps or (20 if args.quick else 200)
        results["algorithm1"] = bench_algorithm1(cars, steps, gen, target_s, 1 if args.quick else 2, args.library,
                                                 (1, 1, 1) if args.quick else (5, 5, 4))
    if "envs" in args.only:
        results["envs"] = bench_envs(args.envs or ENVS_N, gen, target_s, repeats)
    if "qlearning" in args.only:
        ql_steps = args.ql_steps or (20 if args.quick else 200)
        results["qlearning"] = bench_qlearning(ql_steps, args.quick, args.seed)
    if "options" in args.only:
        results["options"] = bench_options(args.option_cars or (8192 if args.quick else 65536), args.option_goals, gen,
                                           target_s, repeats)
    if "vi" in args.only:
        results["vi"] = bench_vi((3, 3, 2) if args.quick else (5, 5, 4), "m1" if args.quick else "m4")
    if "controller" in args.only:
        results["controller"] = bench_controller(args.decisions or (4 if args.quick else 16), gen,
                                                 1 if args.quick else 3, args.library,
                                                 (2, 2, 1) if args.quick else (5, 5, 4))
    print(markdown(results))
    args.out.write_text(json.dumps(results, indent=2) + "\n")
    return results


if __name__ == "__main__":
    main()
