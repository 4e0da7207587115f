"""The option executor's step and Algorithm 1's batched step, compiled (numba): one loop over cars where torch runs
some forty tensor operations a step, each a pass over memory.

``FusedStep`` is ``OptionExecutor.step`` for a library whose two option sets act on successor values in one merged
numbering (``options.MergedTables``): per car, in one pass, its option-frame state (``frames.TrackFrames.to_local``),
its grid corners (``grid.PlanarLocator``), the nine interpolated action costs ``min(1 + U, cap)`` of its option
(``options.successor_costs``), the greedy action with the stall rule (``learners.base.greedy``), recoded for a
mirrored tile (``frames.recode_action``), the track step (``sim.track_step``) and, for a stopped car whose speeding
up straight on crashed, the choice without it and the step again. ``AlgorithmOne`` is the rest of
``abstract.qlearning._Run``'s step: the entering cars' cells, true costs and scores, the completion update (the
targets of one entry reduced to their mean, summed in car order), the entry records, the option choices and the
restarts; the random draws stay torch's (``torch.Generator``), in the same order.

The same operations on the same numbers in the same order as the torch path, so the same results bit for bit
(IEEE arithmetic: no fast math, no fused multiply-add); ``tests/test_fused.py`` compares the two on every kind of
car and on whole runs of Algorithm 1. The loops over cars run in chunks on torch's thread count.

The kernels are compiled once per machine into numba's cache (beside this file, or the user's cache where that is
not writable) and loaded by ``warm_up``, which the experiment calls before any timed stage. Without numba, or with
``TA_TORCH_FUSED=0`` in the environment, ``available()`` is False and everything runs its torch path.
"""

from __future__ import annotations

import contextlib
import math
import os
import time
from collections.abc import Iterator

import numpy as np
import torch

from ta_torch.domain import KEEPS_SPEED_OR_SLOWS, SPEED_STEP, STRAIGHT_ON
from ta_torch.learners.actions import ACTION_PREFERENCE
from ta_torch.sim import COS_TABLE, HEADING_STEP, MAX_SPEED, N_HEADINGS, N_SPEEDS, SIN_TABLE, StepResult
from ta_torch.track import EPS, HALF_WIDTH, TURN_CENTRE_Y, TURN_R_IN, TURN_R_OUT, TileRows

try:
    import numba
except ImportError:  # pragma: no cover - numba is a dependency; this keeps the torch path usable without it
    numba = None

_ENABLED = numba is not None and os.environ.get("TA_TORCH_FUSED", "1") != "0"

def available() -> bool:
    """Whether the fused step runs (numba imported and not switched off by ``TA_TORCH_FUSED=0``)."""
    return _ENABLED


@contextlib.contextmanager
def disabled() -> Iterator[None]:
    """The torch path inside (for executors and learners made inside): to compare the two, or to profile torch."""
    global _ENABLED
    before, _ENABLED = _ENABLED, False
    try:
        yield
    finally:
        _ENABLED = before


def _njit(fn=None, parallel=False):
    """``numba.njit`` (compiled once per machine into numba's cache, IEEE arithmetic: no fast math); the plain
    function without numba."""
    if fn is None:
        return lambda f: _njit(f, parallel)
    if numba is None:
        return fn
    return numba.njit(cache=True, nogil=True, error_model="numpy", parallel=parallel)(fn)


prange = numba.prange if numba is not None else range


# the step's constants, frozen into the compiled code: the numbers the torch path computes with
cos_table, sin_table = COS_TABLE.numpy().copy(), SIN_TABLE.numpy().copy()
pref = ACTION_PREFERENCE.numpy().astype(np.float32).copy()
keeps = KEEPS_SPEED_OR_SLOWS.numpy().copy()
half, nh = float(N_HEADINGS // 2), float(N_HEADINGS)
vmax, stop, n_speeds = float(N_SPEEDS - 1), SPEED_STEP / 2, float(round(MAX_SPEED / SPEED_STEP))
heading_step, speed_step, by_ten = HEADING_STEP, SPEED_STEP, SPEED_STEP == 0.1  # sim.move: /10 keeps 0.3 exact
r_in2, r_out2, tcy, half_width, eps = TURN_R_IN**2, TURN_R_OUT**2, TURN_CENTRE_Y, HALF_WIDTH, EPS
exit_half, straight_on, half_pi = HALF_WIDTH + 2 * EPS, STRAIGHT_ON, math.pi / 2

@_njit
def wrap(index):  # sim.wrap_index: remainder(index + 18, 36) - 18, as torch.remainder (a - b * floor(a / b))
    a = index + half
    return a - nh * np.floor(a / nh) - half

@_njit
def tile_margin(lx, ly, is_turn):  # track.tile_margin
    if is_turn:
        r2 = lx * lx + (ly - tcy) * (ly - tcy)
        radial = min(r2 - r_in2, r_out2 - r2) * 0.25
        return min(min(lx, tcy - ly), radial) + eps
    return min(min(lx, 1.0 - lx), half_width - abs(ly)) + eps

@_njit
def track_step(sim, n_tiles, x, y, h, v, k, action, out_state, out_tile, out_code, i):
    """sim.track_step for one car: writes its new state, tile and outcome (0 stay, 1 advance, 2 finish,
    3 crash) at row ``i``."""
    af = float(action)
    ia = np.floor((af + 0.5) / 3.0)
    d_heading, d_speed = ia - 1.0, af - 3.0 * ia - 1.0
    h_idx = wrap(np.rint(h / heading_step) + d_heading)
    v_idx = min(max(np.rint(v / speed_step) + d_speed, 0.0), vmax)
    heading = h_idx * heading_step
    speed = v_idx / 10.0 if by_ten else v_idx * speed_step
    lookup = int(h_idx + half)
    mx, my = x + speed * cos_table[lookup], y + speed * sin_table[lookup]
    ox, oy, c, s, mirror = sim[k, 0], sim[k, 1], sim[k, 2], sim[k, 3], sim[k, 4]
    is_turn, mirror_next, is_turn_next = sim[k, 5] > 0.5, sim[k, 6], sim[k, 7] > 0.5
    dx, dy = mx - ox, my - oy
    lx, ly = c * dx + s * dy, mirror * (c * dy - s * dx)
    if is_turn:
        ex, ey = ly - tcy, tcy - lx
    else:
        ex, ey = lx - 1.0, ly
    ny = ey * mirror * mirror_next
    last = k == n_tiles - 1
    onward = 1.0 if last else tile_margin(ex, ny, is_turn_next)
    if tile_margin(lx, ly, is_turn) >= 0:
        code = 0
    elif min(min(ex, exit_half - abs(ey)), onward) > 0:
        code = 2 if last else 1
    else:
        code = 3
    legal = code != 3
    out_state[i, 0] = mx if legal else x
    out_state[i, 1] = my if legal else y
    out_state[i, 2] = heading
    out_state[i, 3] = speed if legal else 0.0
    out_tile[i] = k + 1 if code == 1 else k
    out_code[i] = code

@_njit
def choose(costs, stopped, unsafe):  # learners.base.greedy with domain.stall_mask: the first minimum
    best, best_value = 0, np.float32(np.inf)
    for a in range(9):
        value = costs[a]
        if stopped and (keeps[a] or (unsafe and a == straight_on)):
            value = np.float32(np.inf)
        value = value - pref[a]
        if value < best_value:
            best, best_value = a, value
    return best

@_njit
def to_local(poses, k, x, y, h, v):  # frames.TrackFrames.to_local of one car
    ox, oy, c, s, m, h0 = poses[k, 0], poses[k, 1], poses[k, 2], poses[k, 3], poses[k, 4], poses[k, 5]
    dx, dy = x - ox, y - oy
    rel = wrap(m * (np.rint(h / heading_step) - h0))
    return c * dx + s * dy, m * (c * dy - s * dx), rel * heading_step, v


@_njit
def locate(local, shape, low, spacing, columns, exact, node_offset):
    """grid.PlanarLocator of one option-frame state on grid shape ``shape``, plus the merged node offset:
    the four corner nodes and their float64 weights."""
    last_x, last_y, low_x, low_y = columns[0, shape], columns[1, shape], columns[2, shape], columns[3, shape]
    stride_x, stride_y = columns[4, shape], columns[5, shape]
    tx = min(max((local[0] - low[0]) / spacing[0], 0.0), last_x)
    ty = min(max((local[1] - low[1]) / spacing[1], 0.0), last_y)
    ix, iy = min(np.floor(tx), low_x), min(np.floor(ty), low_y)
    fx, fy = tx - ix, ty - iy
    x0, x1 = ix * stride_x, min(ix + 1.0, last_x) * stride_x
    y0, y1 = iy * stride_y, min(iy + 1.0, last_y) * stride_y
    base = 0.0
    for d in range(exact.shape[0]):  # the exact dimensions: (periodic, node count, stride)
        near = np.rint((local[2 + d] - low[2 + d]) / spacing[2 + d])
        n = exact[d, 1]
        near = near - n * np.floor(near / n) if exact[d, 0] > 0.5 else min(max(near, 0.0), n - 1.0)
        base = near * exact[d, 2] if d == 0 else base + near * exact[d, 2]
    offset = node_offset[shape]
    nodes = (int(base + x0 + y0) + offset, int(base + x0 + y1) + offset,
             int(base + x1 + y0) + offset, int(base + x1 + y1) + offset)
    wx, wy = 1.0 - fx, 1.0 - fy
    return nodes, (wx * wy, wx * fy, fx * wy, fx * fy)


@_njit
def recode(action, mirror):  # frames.recode_action
    return action + 3 * (2 - 2 * (action // 3)) if mirror < 0 else action


@_njit(parallel=True)
def executor_step(state, tile, goal, poses, sim, turn_code, low, spacing, columns, exact, node_offset,
                  action_index, values, cap, n_tiles, out_state, out_tile, out_code):
    """OptionExecutor.step for ``state (N, 4)``, ``tile (N,)``, ``goal (N,)``; writes ``out_*``. Chunks of cars
    on the threads numba is given (``numba.set_num_threads``), each car on its own."""
    n = state.shape[0]
    n_chunks = (n + 255) // 256
    one = np.float32(1.0)
    for chunk in prange(n_chunks):
        costs = np.empty(9, dtype=np.float32)
        for i in range(chunk * 256, min(n, chunk * 256 + 256)):
            x, y, h, v = state[i, 0], state[i, 1], state[i, 2], state[i, 3]
            k = tile[i]
            local = to_local(poses, k, x, y, h, v)
            nodes, w = locate(local, turn_code[k], low, spacing, columns, exact, node_offset)
            weights = (np.float32(w[0]), np.float32(w[1]), np.float32(w[2]), np.float32(w[3]))
            # options.successor_costs: min(1 + U, cap) weighted, summed over the corners in order
            g = goal[i]
            for a in range(9):
                total = np.float32(0.0)
                for corner in range(4):
                    q = min(values[action_index[nodes[corner], a] + g] + one, cap)
                    total = total + q * weights[corner]
                costs[a] = total
            stopped = v < stop
            mirror = poses[k, 4]
            action = recode(choose(costs, stopped, False), mirror)
            track_step(sim, n_tiles, x, y, h, v, k, action, out_state, out_tile, out_code, i)
            if stopped and action == straight_on and out_code[i] == 3:  # the look-ahead: choose again without it
                action = recode(choose(costs, stopped, True), mirror)
                track_step(sim, n_tiles, x, y, h, v, k, action, out_state, out_tile, out_code, i)


@_njit
def exit_cell(poses, turn_code, k, x, y, h, v, n_u, n_h, n_v):
    """OptionExecutor.exit_cell of one car that just left tile ``k`` (partition.Partition.cell)."""
    local = to_local(poses, k, x, y, h, v)
    turn = turn_code[k] == 1
    ey = tcy - local[0] if turn else local[1]
    h_rel = local[2] - (half_pi if turn else 0.0)
    u = min(max(ey, -0.5), 0.5)
    bu = min(max(np.floor((u + 0.5) * n_u), 0.0), n_u - 1.0)
    h_steps = np.rint(h_rel / heading_step) + 9.0
    bh = min(max(np.floor(h_steps * n_h / 18.0), 0.0), n_h - 1.0)
    bv = min(max(np.ceil(np.rint(v / speed_step) * n_v / n_speeds) - 1.0, 0.0), n_v - 1.0)
    return int((bu * n_h + bh) * n_v + bv)


@_njit
def true_costs_into(poses, turn_code, k, x, y, h, v, low, spacing, columns, exact, node_offset, true_rows, v_true,
                    out):
    """OptionExecutor.true_costs of one car in tile ``k``: every option's interpolated true cost into ``out (G,)``,
    the weighted corner rows summed in order (options.interpolate_rows)."""
    nodes, w = locate(to_local(poses, k, x, y, h, v), turn_code[k], low, spacing, columns, exact, node_offset)
    w0, w1, w2, w3 = np.float32(w[0]), np.float32(w[1]), np.float32(w[2]), np.float32(w[3])
    r0, r1, r2, r3 = true_rows[nodes[0]], true_rows[nodes[1]], true_rows[nodes[2]], true_rows[nodes[3]]
    for g in range(v_true.shape[1]):
        out[g] = ((v_true[r0, g] * w0 + v_true[r1, g] * w1) + v_true[r2, g] * w2) + v_true[r3, g] * w3


@_njit(parallel=True)
def entering(new_state, new_tile, tile, going, poses, turn_code, partition, low, spacing, columns, exact,
             node_offset, true_rows, v_true, completion, counts, n_cells, new_cell, costs, scores, target):
    """The cars entering their next tile (``going (M,)``): their cells there, every option's true cost and score
    ``(M, G)``, and the target of the option they ended: the least score over the entries some car has updated
    (``inf`` if none). In chunks of cars on numba's threads."""
    n_goals = v_true.shape[1]
    m = going.shape[0]
    for chunk in prange((m + 63) // 64):
        for j in range(chunk * 64, min(m, chunk * 64 + 64)):
            i = going[j]
            x, y, h, v = new_state[i, 0], new_state[i, 1], new_state[i, 2], new_state[i, 3]
            c = exit_cell(poses, turn_code, tile[i], x, y, h, v, partition[0], partition[1], partition[2])
            new_cell[j] = c
            k = new_tile[i]
            true_costs_into(poses, turn_code, k, x, y, h, v, low, spacing, columns, exact, node_offset, true_rows,
                            v_true, costs[j])
            row = (k * n_cells + c) * n_goals
            best = np.float32(np.inf)  # over the entries some car has updated only
            for g in range(n_goals):
                score = costs[j, g] + completion[row + g]
                scores[j, g] = score
                if counts[row + g] > 0 and score < best:
                    best = score
            target[j] = best


@_njit
def update_completion(code, tile, cell, goal, limit, option_age, lap_age, lap_step_limit, going_target, n_cells,
                      n_goals, completion, counts, failure_cost, alpha, sums, hits, touched, failed):
    """The rest of Algorithm 1's batched step (``abstract.qlearning._Run._step``) after the cars' option step
    ``code (N,)`` (0 stay, 1 advance, 2 finish, 3 crash) and ``entering``: the option and lap ages (in place),
    ``failed (N,)``, and the completion update of every ended option (in place), as ``update_means_``: the targets
    of one entry reduced to their mean (summed in car order) and count. ``sums``, ``hits`` ``(E,)`` are zeros, and
    are left so. Returns the (finished, failed, ended) counts."""
    n_finished, n_failed, n_ended, n_touched, j = 0, 0, 0, 0, 0
    for i in range(code.shape[0]):  # in car order: the order of the sums
        option_age[i] += 1
        lap_age[i] += 1
        outcome = code[i]
        cut = outcome != 1 and outcome != 2 and (option_age[i] >= limit[i] or lap_age[i] >= lap_step_limit)
        failed[i] = cut
        if outcome == 1:
            target = going_target[j]
            j += 1
        elif outcome == 2:
            target = np.float32(0.0)
            n_finished += 1
        elif cut:
            target = failure_cost
            n_failed += 1
        else:
            continue
        n_ended += 1
        if not np.isfinite(target):
            continue
        entry = (tile[i] * n_cells + cell[i]) * n_goals + goal[i]
        if hits[entry] == 0:
            touched[n_touched] = entry
            n_touched += 1
        hits[entry] += np.float32(1.0)
        sums[entry] += target
    for t in range(n_touched):  # distinct entries
        entry = touched[t]
        n_hits, before, old = hits[entry], counts[entry], completion[entry]
        step = max(n_hits / (before + n_hits), alpha)
        completion[entry] = old + step * (sums[entry] / n_hits - old)
        counts[entry] = before + n_hits
        hits[entry], sums[entry] = 0.0, 0.0
    return n_finished, n_failed, n_ended


@_njit
def record_entries(buffer_state, buffer_costs, filled, state, tile, cell, costs, n_cells, size):
    """EntryBuffers.record: cars ``(M,)`` take their (tile, cell)'s next free slot in car order; the ones beyond the
    last slot are dropped. ``buffer_state (K * n_cells * size, 4)``, ``buffer_costs (K * n_cells * size, G)``,
    ``filled (K * n_cells,)``."""
    for j in range(state.shape[0]):
        group = tile[j] * n_cells + cell[j]
        slot = filled[group]
        if slot < size:
            flat = group * size + slot
            buffer_state[flat, :] = state[j, :]
            buffer_costs[flat, :] = costs[j, :]
            filled[group] = slot + 1


@_njit
def first_min(row):
    """The first index of the least value (``torch.min(dim).indices``, ``argmin``)."""
    best, value = 0, row[0]
    for g in range(1, row.shape[0]):
        if row[g] < value:
            best, value = g, row[g]
    return best


@_njit(parallel=True)
def choose_options(scores, costs, explore, pick, step_limit, goal):
    """``abstract.qlearning._Run._choose``: the first least score of each car; an exploring car (``explore (E,)``)
    takes the ``floor(pick n)``-th of the ``n`` options that can finish in time (option 0 where there is none)."""
    m = scores.shape[0]
    for chunk in prange((m + 63) // 64):
        for j in range(chunk * 64, min(m, chunk * 64 + 64)):
            goal[j] = first_min(scores[j])
    for e in range(explore.shape[0]):  # distinct cars
        j = explore[e]
        allowed = 0
        for g in range(costs.shape[1]):
            if costs[j, g] < step_limit:
                allowed += 1
        rank = int(np.floor(np.float64(pick[e]) * allowed))
        goal[j] = 0
        for g in range(costs.shape[1]):
            if costs[j, g] < step_limit:
                if rank == 0:
                    goal[j] = g
                    break
                rank -= 1


@_njit
def sample_entries(filled, buffer_state, buffer_costs, low, draw, at_start, start_state, start_costs, n_cells, size,
                   state, tile, cell, costs):
    """``abstract.qlearning._Run.near_front`` after its draws: car ``j`` restarts at the start where ``at_start[j]``,
    else at recorded entry number ``draw[j]`` of tiles ``>= low`` (the slots in use, in (tile, cell, slot) order,
    ``EntryBuffers.sample``), with its true costs."""
    groups = filled.shape[0] - low * n_cells
    ends = np.empty(groups, dtype=np.int64)  # the slots in use up to and including each group
    total = 0
    for q in range(groups):
        total += filled[low * n_cells + q]
        ends[q] = total
    for j in range(draw.shape[0]):
        if at_start[j]:
            k, c = 0, 0
            state[j, :] = start_state
            costs[j, :] = start_costs
        else:
            q = np.searchsorted(ends, draw[j], side="right")  # the group holding used slot draw[j]
            slot = draw[j] - (ends[q - 1] if q > 0 else 0)
            group = low * n_cells + q
            k, c = group // n_cells, group % n_cells
            state[j, :] = buffer_state[group * size + slot]
            costs[j, :] = buffer_costs[group * size + slot]
        tile[j], cell[j] = k, c


@_njit
def assign_going(going, new_cell, goal, limit, cell_dst, goal_dst, limit_dst, option_age):
    """The cars that entered their next tile (``going (M,)``, distinct) take their new cells, options and limits;
    their option ages restart at 0."""
    for j in range(going.shape[0]):
        i = going[j]
        cell_dst[i], goal_dst[i], limit_dst[i], option_age[i] = new_cell[j], goal[j], limit[j], 0


@_njit
def assign_restart(again, state, tile, cell, goal, limit, state_dst, tile_dst, cell_dst, goal_dst, limit_dst,
                   option_age, lap_age):
    """The cars that finished or failed (``again (R,)``, distinct) take their restart states and options; their
    ages restart at 0."""
    for j in range(again.shape[0]):
        i = again[j]
        state_dst[i, :] = state[j, :]
        tile_dst[i], cell_dst[i], goal_dst[i], limit_dst[i] = tile[j], cell[j], goal[j], limit[j]
        option_age[i], lap_age[i] = 0, 0


@_njit
def option_limits(costs, goal, step_limit, stuck_slack, out):
    """``abstract.qlearning._Run._limit``: the step at which each car's option is cut off."""
    for j in range(costs.shape[0]):
        expected = min(costs[j, goal[j]], step_limit)
        out[j] = int(min(np.ceil(expected) + stuck_slack, step_limit))


def warm_up() -> float:
    """Compile, or load from numba's cache, every kernel for the argument types the engine passes, on empty
    batches: a caller runs this before a timed stage (loading them takes a few tenths of a second, compiling
    them the first time on a machine some seconds). Returns the seconds it took; 0 without numba."""
    if not _ENABLED:
        return 0.0
    start = time.perf_counter()
    set_threads()
    f8, i8, f4 = np.float64, np.int64, np.float32
    z = lambda *shape, dtype=f8: np.zeros(shape, dtype=dtype)
    locator = (z(4), z(4), z(6, 2), z(2, 3), z(2, dtype=i8))
    cars = [z(0, dtype=i8) for _ in range(6)]  # tile, cell, goal, limit, option age, lap age
    executor_step(z(0, 4), z(0, dtype=i8), z(0, dtype=i8), z(1, 6), z(1, 8), z(1, dtype=i8), *locator,
                  z(1, 9, dtype=np.int32), z(1, dtype=f4), f4(1.0), 1, z(0, 4), z(0, dtype=i8), z(0, dtype=np.int8))
    entering(z(0, 4), z(0, dtype=i8), z(0, dtype=i8), z(0, dtype=i8), z(1, 6), z(1, dtype=i8), z(3), *locator,
             z(1, dtype=i8), z(1, 1, dtype=f4), z(1, dtype=f4), z(1, dtype=f4), 1, z(0, dtype=i8), z(0, 1, dtype=f4),
             z(0, 1, dtype=f4), z(0, dtype=f4))
    update_completion(z(0, dtype=np.int8), *cars, 1, z(0, dtype=f4), 1, 1, z(1, dtype=f4), z(1, dtype=f4), f4(1.0),
                      f4(0.1), z(1, dtype=f4), z(1, dtype=f4), z(0, dtype=i8), z(0, dtype=np.bool_))
    record_entries(z(1, 4), z(1, 1, dtype=f4), z(1, dtype=i8), z(0, 4), z(0, dtype=i8), z(0, dtype=i8),
                   z(0, 1, dtype=f4), 1, 1)
    choose_options(z(0, 1, dtype=f4), z(0, 1, dtype=f4), z(0, dtype=i8), z(0, dtype=f4), f4(1.0), z(0, dtype=i8))
    option_limits(z(0, 1, dtype=f4), z(0, dtype=i8), f4(1.0), f4(1.0), z(0, dtype=i8))
    sample_entries(z(1, dtype=i8), z(1, 4), z(1, 1, dtype=f4), 0, z(0, dtype=i8), z(0, dtype=np.bool_), z(4),
                   z(1, dtype=f4), 1, 1, z(0, 4), z(0, dtype=i8), z(0, dtype=i8), z(0, 1, dtype=f4))
    assign_going(*[z(0, dtype=i8) for _ in range(8)])
    assign_restart(z(0, dtype=i8), z(0, 4), *[z(0, dtype=i8) for _ in range(4)], z(0, 4),
                   *[z(0, dtype=i8) for _ in range(6)])
    return time.perf_counter() - start


_POOL_STARTED = False


@_njit(parallel=True)
def _start_pool(out):
    for i in prange(out.shape[0]):
        out[i] = i


def set_threads() -> None:
    """The compiled loops run on as many threads as torch's ops (``torch.set_num_threads``, the learners'
    ``threads``), at most numba's pool. Numba's OpenMP pool is torch's (one libgomp in the process): starting it
    sets the process's OpenMP thread count to numba's default, so the first call starts it and gives torch its
    count back."""
    global _POOL_STARTED
    threads = torch.get_num_threads()
    if not _POOL_STARTED:
        _start_pool(np.zeros(1, dtype=np.int64))
        torch.set_num_threads(threads)
        _POOL_STARTED = True
    numba.set_num_threads(max(1, min(threads, numba.config.NUMBA_NUM_THREADS)))


class FusedStep:
    """``OptionExecutor.step`` of one executor, fused (module docstring): built from its frames, its simulator's
    tile table and its merged tables, which it reads in place (numpy views of the same memory)."""

    def __init__(self, executor):
        from ta_torch.options import CAP

        merged = executor.merged
        locator = merged._locator
        self.n_tiles = executor.sim.n_tiles
        self.poses = executor.frames._poses.contiguous().numpy()
        self._sim = TileRows(executor.sim.table).rows.numpy()  # (K + 1, 8): the simulator's tile constants
        self.turn = executor._turn_code.contiguous().numpy()
        exact = np.array([[float(p), n, s] for p, n, s in locator._exact], dtype=np.float64).reshape(-1, 3)
        # where a state lies on the merged grids: (low, spacing, columns, exact dimensions, node offsets)
        self.locator = (locator.low.numpy(), locator.spacing.numpy(), locator._columns.numpy(), exact,
                        merged.node_offset.numpy())
        self._merged = merged
        # the options' own tables are read on the first step: a stage that reads true costs only (the DP on its
        # stored option model) never holds them
        self._tables: tuple[np.ndarray, np.ndarray] | None = None
        self._cap = np.float32(CAP)

    def _successors(self) -> tuple[np.ndarray, np.ndarray]:
        """The merged successor positions ``(M_S + M_L, 9)`` and values (flat), placed on first use."""
        if self._tables is None:
            self._tables = self._merged.action_index.numpy(), self._merged.part("succ").view(-1).numpy()
        return self._tables

    def true_tables(self) -> tuple[np.ndarray, np.ndarray]:
        """``(M_S + M_L,)`` rows of every node in the merged true costs ``(R, G)`` (read on first use)."""
        return self._merged.true_rows.numpy(), self._merged.part("v_true").numpy()

    def codes(self, state: torch.Tensor, tile: torch.Tensor, goal: torch.Tensor
              ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """New states ``(N, 4)``, tiles ``(N,)`` and outcome codes ``(N,)`` int8 (0 stay, 1 advance, 2 finish,
        3 crash) of cars following option ``goal`` for one step."""
        set_threads()
        n = state.shape[0]
        out_state = torch.empty(n, 4, dtype=torch.float64)
        out_tile = torch.empty(n, dtype=torch.long)
        code = torch.empty(n, dtype=torch.int8)
        executor_step(state.contiguous().numpy(), tile.contiguous().numpy(), goal.contiguous().numpy(),
                      self.poses, self._sim, self.turn, *self.locator, *self._successors(), self._cap,
                      self.n_tiles, out_state.numpy(), out_tile.numpy(), code.numpy())
        return out_state, out_tile, code

    def __call__(self, state: torch.Tensor, tile: torch.Tensor, goal: torch.Tensor) -> StepResult:
        out_state, out_tile, code = self.codes(state, tile, goal)
        return StepResult(out_state, out_tile, code == 2, code == 3, code == 1)


class AlgorithmOne:
    """The batched step of Algorithm 1 (``abstract.qlearning._Run``) after the option step, fused: the same tables
    updated in place and the same results, bit for bit, as its torch path."""

    def __init__(self, step: FusedStep, partition, completion: torch.Tensor, counts: torch.Tensor, learner):
        self.step = step
        self.true_rows, self.v_true = step.true_tables()
        self.partition = np.array([partition.n_u, partition.n_h, partition.n_v], dtype=np.float64)
        self.n_cells = partition.n_cells
        self.completion, self.counts = completion.view(-1).numpy(), counts.numpy()
        self.sums = np.zeros(counts.numel(), dtype=np.float32)
        self.hits = np.zeros(counts.numel(), dtype=np.float32)
        self.failure_cost, self.alpha = np.float32(learner.failure_cost), np.float32(learner.alpha)
        self.lap_step_limit = learner.lap_step_limit
        self.step_limit, self.stuck_slack = np.float32(learner.option_step_limit), np.float32(learner.stuck_slack)

    def after_step(self, cars, code: torch.Tensor, new_state: torch.Tensor, new_tile: torch.Tensor):
        """``(failed (N,), going (M,), new cells (M,), scores (M, G), true costs (M, G), (finished, failed, ended)
        counts)``; the cars' ages and the completion values and counts updated in place."""
        n_goals = self.v_true.shape[1]
        going = (code == 1).nonzero().flatten()
        m = len(going)
        failed = torch.empty(len(code), dtype=torch.bool)
        new_cell = torch.empty(m, dtype=torch.long)
        costs = torch.empty(m, n_goals, dtype=torch.float32)
        scores = torch.empty(m, n_goals, dtype=torch.float32)
        target = torch.empty(m, dtype=torch.float32)
        st = self.step
        set_threads()
        entering(new_state.numpy(), new_tile.numpy(), cars.tile.numpy(), going.numpy(), st.poses, st.turn,
                 self.partition, *st.locator, self.true_rows, self.v_true, self.completion, self.counts, self.n_cells,
                 new_cell.numpy(), costs.numpy(), scores.numpy(), target.numpy())
        counts = update_completion(
            code.numpy(), cars.tile.numpy(), cars.cell.numpy(), cars.goal.numpy(), cars.limit.numpy(),
            cars.option_age.numpy(), cars.lap_age.numpy(), self.lap_step_limit, target.numpy(), self.n_cells, n_goals,
            self.completion, self.counts, self.failure_cost, self.alpha, self.sums, self.hits,
            np.empty(len(code), dtype=np.int64), failed.numpy())
        return failed, going, new_cell, scores, costs, counts

    def choose(self, scores: torch.Tensor, costs: torch.Tensor, explore: torch.Tensor, pick: torch.Tensor
               ) -> torch.Tensor:
        set_threads()
        goal = torch.empty(len(scores), dtype=torch.long)
        choose_options(scores.contiguous().numpy(), costs.contiguous().numpy(), explore.numpy(), pick.numpy(),
                       self.step_limit, goal.numpy())
        return goal

    def sample_entries(self, buffers, low: int, draw: torch.Tensor, at_start: torch.Tensor, start_state: torch.Tensor,
                       start_costs: torch.Tensor):
        """``(state (m, 4), tile (m,), cell (m,), costs (m, G))``: ``sample_entries``."""
        m, n_goals = len(draw), buffers.n_goals
        state, costs = torch.empty(m, 4, dtype=torch.float64), torch.empty(m, n_goals, dtype=torch.float32)
        tile, cell = torch.empty(m, dtype=torch.long), torch.empty(m, dtype=torch.long)
        sample_entries(buffers.filled.view(-1).numpy(), buffers.state.view(-1, 4).numpy(),
                       buffers.costs.view(-1, n_goals).numpy(), low, draw.numpy(), at_start.numpy(),
                       start_state.contiguous().numpy(), start_costs.contiguous().numpy(), buffers.n_cells,
                       buffers.size, state.numpy(), tile.numpy(), cell.numpy(), costs.numpy())
        return state, tile, cell, costs

    def assign_going(self, cars, going: torch.Tensor, new_cell: torch.Tensor, goal: torch.Tensor,
                     limit: torch.Tensor) -> None:
        assign_going(going.numpy(), new_cell.numpy(), goal.numpy(), limit.numpy(), cars.cell.numpy(),
                     cars.goal.numpy(), cars.limit.numpy(), cars.option_age.numpy())

    def assign_restart(self, cars, again: torch.Tensor, fresh) -> None:
        assign_restart(again.numpy(), fresh.state.contiguous().numpy(), fresh.tile.contiguous().numpy(),
                       fresh.cell.contiguous().numpy(), fresh.goal.numpy(), fresh.limit.numpy(), cars.state.numpy(),
                       cars.tile.numpy(), cars.cell.numpy(), cars.goal.numpy(), cars.limit.numpy(),
                       cars.option_age.numpy(), cars.lap_age.numpy())

    def limits(self, costs: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        out = torch.empty(len(goal), dtype=torch.long)
        option_limits(costs.contiguous().numpy(), goal.numpy(), self.step_limit, self.stuck_slack, out.numpy())
        return out


__all__ = ["AlgorithmOne", "FusedStep", "available", "disabled", "warm_up"]
