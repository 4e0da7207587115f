"""The kernels of the compiled path (numba, ``ta_torch.fused``): the option executor's step and Algorithm 1's
batched step as loops over cars, each kernel the same operations on the same numbers in the same order as the torch
code it names (IEEE arithmetic: no fast math, no fused multiply-add), so the same results bit for bit.

``ta_torch.fused`` binds them to an executor and a learner (``FusedStep``, ``AlgorithmOne``) and compiles or loads
them (``warm_up``); ``tests/test_fused.py`` compares each with its torch counterpart. Without numba each kernel is
its plain Python function (never run: ``fused.available()`` is False).
"""

from __future__ import annotations

import math

import numpy as np

from ta_torch.domain import KEEPS_SPEED_OR_SLOWS, SPEED_STEP, STRAIGHT_ON
from ta_torch.learners.actions import ACTION_PREFERENCE
from ta_torch.sim import COS_TABLE, HEADING_STEP, MAX_SPEED, N_HEADINGS, N_SPEEDS, SIN_TABLE
from ta_torch.track import EPS, HALF_WIDTH, TURN_CENTRE_Y, TURN_R_IN, TURN_R_OUT

try:
    import numba
except ImportError:  # pragma: no cover - numba is a dependency; this keeps the torch path usable without it
    numba = None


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
def choose(costs, stopped, unsafe):  # learners.actions.greedy with domain.stall_mask: the first minimum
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
            # option_tables.successor_costs: min(1 + U, cap) weighted, summed over the corners in order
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
    the weighted corner rows summed in order (option_tables.interpolate_rows)."""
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
    """The rest of Algorithm 1's batched step (``abstract.steps.TorchSteps.step``) after the cars' option step
    ``code (N,)`` (0 stay, 1 advance, 2 finish, 3 crash) and ``entering``: the option and lap ages (in place),
    ``failed (N,)``, and the completion update of every ended option (in place), as ``steps.update_means_``: the targets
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
    """``abstract.qlearning.EntryBuffers.record``: cars ``(M,)`` take their (tile, cell)'s next free slot in car
    order; the ones beyond the last slot are dropped. ``buffer_state (K * n_cells * size, 4)``, ``buffer_costs
    (K * n_cells * size, G)``, ``filled (K * n_cells,)``."""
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
    """``abstract.steps.TorchSteps.choose``: the first least score of each car; an exploring car (``explore (E,)``)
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
    """``abstract.steps.TorchSteps.sample_entries`` after its draws: car ``j`` restarts at the start where
    ``at_start[j]``, else at recorded entry number ``draw[j]`` of tiles ``>= low`` (the slots in use, in (tile, cell,
    slot) order, ``EntryBuffers.sample``), with its true costs."""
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
    """``abstract.steps.TorchSteps.limits``: the step at which each car's option is cut off."""
    for j in range(costs.shape[0]):
        expected = min(costs[j, goal[j]], step_limit)
        out[j] = int(min(np.ceil(expected) + stuck_slack, step_limit))


@_njit(parallel=True)
def start_pool(out):
    """Starts numba's thread pool (``fused.set_threads``)."""
    for i in prange(out.shape[0]):
        out[i] = i


@_njit
def entry_corners(code, next_key, next_offset, spacing, size, row_of, missing, rows, weights):
    """The corners of every end state of a context table in the next tile's table, for ``entry_values``: over rows
    ``(R, G)`` (``code`` uint8, ``next_key`` int32, ``next_offset (R, G, 2)`` float32), into ``rows (R, G, 4)`` int32
    (the next table's rows, from ``row_of`` over its grid's nodes: ``spacing (2,)`` in x and y, ``size (4,)``) and
    ``weights (R, G, 4)`` float32, the corners' weights of ``model_keys.decode_corners`` rescaled over the corners in
    the next table (row ``missing`` is none). An outcome that did not go on, or has no corner there, gets ``rows``
    -1 (its weights 0)."""
    n_rows, n_goals = code.shape
    plane = size[2] * size[3]
    stride = size[1] * plane
    for r in range(n_rows):
        for g in range(n_goals):
            rows[r, g, 0] = -1
            for corner in range(4):
                weights[r, g, corner] = 0.0
            if code[r, g] != 0:  # finished, failed or not run: nothing to interpolate
                continue
            key = np.int64(next_key[r, g])
            ix = key // stride
            iy = (key - ix * stride) // plane
            base = key - ix * stride - iy * plane
            t0 = min(max(ix + np.float64(next_offset[r, g, 0]) / spacing[0], 0.0), size[0] - 1.0)
            t1 = min(max(iy + np.float64(next_offset[r, g, 1]) / spacing[1], 0.0), size[1] - 1.0)
            x0 = np.int64(min(np.floor(t0), max(size[0] - 2, 0)))
            y0 = np.int64(min(np.floor(t1), max(size[1] - 2, 0)))
            fx, fy = t0 - x0, t1 - y0
            x1, y1 = min(x0 + 1, size[0] - 1), min(y0 + 1, size[1] - 1)
            total = 0.0
            for corner in range(4):
                xi = x1 if corner >= 2 else x0
                yi = y1 if corner % 2 == 1 else y0
                w = (fx if corner >= 2 else 1.0 - fx) * (fy if corner % 2 == 1 else 1.0 - fy)
                row = row_of[base + xi * stride + yi * plane]
                if w > 0 and row != missing:
                    rows[r, g, corner] = row
                    weights[r, g, corner] = w
                    total += w
                else:
                    rows[r, g, corner] = 0
            if total > 1e-9:
                for corner in range(4):
                    weights[r, g, corner] = weights[r, g, corner] / total
            else:
                rows[r, g, 0] = -1
                for corner in range(4):
                    weights[r, g, corner] = 0.0


@_njit
def entry_backup(code, steps, rows, weights, w_next, failure_cost, out):
    """``entry_values``' backup of one tile, ``W_k(n) = min_g Q_k(n, g)``, into ``out (R,)``: over rows ``(R, G)`` of
    its context table (``code`` uint8, ``steps`` int32) and the corners of their end states in the next tile's table
    (``entry_corners``: ``rows``, ``weights (R, G, 4)``), with the next tile's values ``w_next`` (float32). The same
    values as ``entry_values``' sparse product up to float rounding."""
    n_rows, n_goals = code.shape
    for r in range(n_rows):
        best = np.inf
        for g in range(n_goals):
            c = code[r, g]
            q = np.float64(steps[r, g])
            if c == 1:  # finished
                pass
            elif c != 0 or rows[r, g, 0] < 0:  # failed, not run, or landed where the next table has no corner
                q += failure_cost
            else:
                for corner in range(4):
                    q += weights[r, g, corner] * w_next[rows[r, g, corner]]
            best = min(best, q)
        out[r] = best
