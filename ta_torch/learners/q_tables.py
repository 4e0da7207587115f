"""Q-learning's tables (``qlearning``'s docstring tells the method): the behaviour policy (epsilon-greedy over the
allowed actions), and the two kinds of tables a run learns, with one batched step of every car each: ``ActionTables``
(``bootstrap="actions"``: goal-major ``(G, M, A)`` action costs, a target reads the landing's least interpolated action
cost) and ``NodeTables`` (``bootstrap="nodes"``: node-major ``(M, A, G)`` action costs and the node values kept beside
them, a target reads the landing's interpolated node values).

Glossary: ``N`` cars, ``C`` corners of a point, ``M`` grid nodes, ``A`` actions, ``G`` goals.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import torch
import torch.nn.functional as F

from ta_torch.domain import stall_mask
from ta_torch.grid import Corners, entry_sums
from ta_torch.learners.actions import ACTION_PREFERENCE, node_stall_mask
from ta_torch.sim import MAX_SPEED, N_ACTIONS

KNOWN_WEIGHT = 1e-6  # a point is known when its known corners carry more than this share of its weight


def _explore(costs: torch.Tensor, speed: torch.Tensor, epsilon: float, generator: torch.Generator,
             forced: torch.Tensor | None = None) -> torch.Tensor:
    """Epsilon-greedy over the allowed actions: ``costs (N, A)`` -> ``(N,)``; cars with ``forced (N,) >= 0``
    take that action instead (exploring starts)."""
    banned = stall_mask(speed)
    best = (costs.masked_fill(banned, float("inf")) - ACTION_PREFERENCE).argmin(1)
    noise = torch.rand(costs.shape, generator=generator).masked_fill(banned, -1.0)
    explore = torch.rand(costs.shape[0], generator=generator) < epsilon
    action = torch.where(explore, noise.argmax(1), best)
    return action if forced is None else torch.where(forced >= 0, forced, action)


class ActionTables:
    """Action values bootstrapped from the landing's least interpolated action cost (``bootstrap="actions"``):
    ``y = 1 + min_a sum_c w_c Q(c, a)`` over the corners whose ``(node, a)`` entry is known. Tables are goal-major,
    ``q (G, M, A)``, with ``cap`` at unknown entries; ``seen (M * A,)`` marks the known ones."""

    def __init__(self, domain, true_values: bool, cap: float):
        g, m = domain.n_goals, domain.n_nodes
        self.q = torch.full((g, m, N_ACTIONS), cap, dtype=torch.float32)
        self.q_true = torch.full_like(self.q, cap) if true_values else None
        self.seen = torch.zeros(m * N_ACTIONS, dtype=torch.bool)  # (node, action) entries that have had an update
        self.terminal_cost = domain.terminal_cost.t().contiguous()  # (G, T)

    def tensors(self) -> dict[str, torch.Tensor]:
        return {"q": self.q, "seen": self.seen, **({"q_true": self.q_true} if self.q_true is not None else {})}

    def load(self, t: dict[str, torch.Tensor]) -> None:
        self.q, self.seen, self.q_true = t["q"], t["seen"], t.get("q_true")

    def step(self, domain, state, tile, goal, forced, epsilon, gen, alpha, cap) -> tuple[object, float]:
        """One batched step of every car: act, simulate, update; returns the transition and the mean |TD error|."""
        q, q_true, seen = self.q, self.q_true, self.seen
        g, m, _ = q.shape
        cars = torch.arange(state.shape[0])
        corners = domain.locate(state, tile)
        costs = _read(q, seen, corners, cap)  # (G, N, A)
        action = _explore(costs[goal, cars], state[:, 3], epsilon, gen, forced)
        tr = domain.step(state, tile, action)
        done = tr.terminal >= 0
        safe = Corners(tr.corners.index.clamp(max=m - 1), tr.corners.weight)
        next_costs = _read(q, seen, safe, cap)  # (G, N, A)
        banned = stall_mask(tr.state[:, 3])[None]
        next_best = next_costs.masked_fill(banned, float("inf")).amin(-1)  # (G, N)
        end_cost = self.terminal_cost[:, tr.terminal.clamp(min=0)]  # (G, N)
        informed = done | (next_best < cap).any(0)  # a landing with no updated action yet teaches nothing
        target = 1.0 + torch.where(done[None], end_cost, next_best).clamp(0.0, cap - 1.0)
        now = costs[:, cars, action]
        per_car = [target - now, target]  # TD errors and targets, (G, N) each
        if q_true is not None:
            chosen = (next_costs.masked_fill(banned, float("inf")) - ACTION_PREFERENCE).argmin(-1, keepdim=True)
            next_true = _read(q_true, seen, safe, cap).gather(-1, chosen).squeeze(-1)
            target_true = 1.0 + torch.where(done[None], torch.zeros_like(next_true), next_true).clamp(0.0, cap - 1.0)
            per_car += [target_true - _read(q_true, seen, corners, cap)[:, cars, action], target_true]
        n_corners = corners.index.shape[1]
        values = torch.stack(per_car)[..., None].expand(-1, -1, -1, n_corners).reshape(len(per_car), g, -1)
        entry, total_w, sums = entry_sums((corners.index * N_ACTIONS + action[:, None]).reshape(-1),
                                          (corners.weight * informed[:, None]).reshape(-1).float(), values)
        old = seen[entry]
        for table, (td, tgt) in zip([t.view(g, -1) for t in (q, q_true) if t is not None], sums.split(2)):
            # the reduction of ``q_learning``'s docstring, per (goal, node, action) entry
            value = torch.where(old, table[:, entry] + alpha * td / total_w.clamp(min=1.0), tgt / total_w)
            table[:, entry] = value.clamp(0.0, cap)
        seen[entry] = True
        delta = (target - now)[:, informed]
        return tr, float(delta.abs().mean()) if delta.numel() else 0.0

    def result(self, domain, cap: float) -> tuple[torch.Tensor, torch.Tensor | None]:
        if self.q_true is None:
            return self.q, None
        best = (self.q.masked_fill(node_stall_mask(domain), float("inf")) - ACTION_PREFERENCE).argmin(-1, keepdim=True)
        return self.q, self.q_true.gather(-1, best).squeeze(-1)


def _read(table: torch.Tensor, seen: torch.Tensor, corners: Corners, cap: float) -> torch.Tensor:
    """Interpolated action costs ``(G, N, A)`` over the corners whose (node, action) entry has been updated,
    their weights renormalised; ``cap`` where no corner has been."""
    g, m, a = table.shape
    n, c = corners.index.shape
    values = table.index_select(1, corners.index.reshape(-1)).view(g, n, c, a)
    known = seen.view(m, a).index_select(0, corners.index.reshape(-1)).view(n, c, a)
    w = corners.weight.to(table.dtype)[:, :, None] * known  # (N, C, A)
    total = w.sum(1)  # (N, A)
    # known corners that carry (almost) no weight do not make a point known: renormalising them would read the
    # value of a far corner (and a floor on the divisor would read a scaled-down one, near zero)
    known_point = total > KNOWN_WEIGHT
    out = (values * w[None]).sum(2) / torch.where(known_point, total, 1.0)[None]
    return torch.where(known_point[None], out, torch.full_like(out, cap))


class _Points(NamedTuple):
    """N query points as flat lists of their corners that carry weight (more than ``KNOWN_WEIGHT``), so that a
    point on a node reads one row, not four; ``F.embedding_bag`` reduces each point's corners.

    Attributes:
        node: ``(K,)`` long corner nodes, point by point.
        weight: ``(K,)`` float32 their weights.
        point: ``(K,)`` long the point of each corner.
        offsets: ``(N,)`` long where each point's corners begin (a point without any has none).
    """

    node: torch.Tensor
    weight: torch.Tensor
    point: torch.Tensor
    offsets: torch.Tensor

    @classmethod
    def of(cls, corners: Corners, use: torch.Tensor | None = None) -> _Points:
        """The weighty corners of ``corners (N, C)``, of the points where ``use (N,)`` is True (default: all)."""
        n, c = corners.index.shape
        keep = corners.weight > KNOWN_WEIGHT
        if use is not None:
            keep &= use[:, None]
        k = keep.view(-1).nonzero().squeeze(1)
        offsets = torch.zeros(n, dtype=torch.long)
        offsets[1:] = keep.sum(1).cumsum(0)[:-1]
        return cls(corners.index.view(-1).index_select(0, k), corners.weight.view(-1).index_select(0, k).float(),
                   torch.div(k, c, rounding_mode="floor"), offsets)

    def total(self, known: torch.Tensor, n: int) -> torch.Tensor:
        """``(N, 1)`` each point's weight on corners where ``known (K,)`` is True."""
        return torch.zeros(n).index_add_(0, self.point, self.weight * known)[:, None]

    def sum(self, table: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
        """``(N, D)`` each point's weighted sum of the rows ``rows (K,)`` of ``table (R, D)`` (0 without corners)."""
        return F.embedding_bag(rows, table, self.offsets, per_sample_weights=self.weight, mode="sum")


UNKNOWN_ACTION = 255  # ``best`` at a node with no known allowed action


@dataclass
class NodeTables:
    """Action values bootstrapped from interpolated node values (``bootstrap="nodes"``), in node-major tables.
    Unknown entries hold 0 here (the cap is applied where they are read).

    Attributes:
        q, q_true: ``(M, A, G)`` float32 action costs and true costs (``q_true`` None without true values).
        seen: ``(M, A)`` bool, the entries that have had an update.
        best: ``(M, G)`` uint8, the greedy action ``a*`` of each node and goal over the node's known allowed actions
            (ties broken by ``ACTION_PREFERENCE``, then toward the first action), ``UNKNOWN_ACTION`` where it has none.
        v, v_true: ``(M, G)`` float32 node values ``Q(n, a*)`` and ``Q_true(n, a*)``; 0 at unknown nodes.
        shifted: ``(M, G)`` float32 ``Q(n, a*) - ACTION_PREFERENCE[a*]``, the key ``a*`` minimises; inf where unknown.
        second: ``(M, G)`` float32, a lower bound of the least key of the node's other known allowed actions (inf:
            none), so that an update that makes ``a*`` dearer rarely needs the node's other actions.
        known: ``(M,)`` bool, nodes with a known allowed action.
        banned: ``(M, A)`` bool, the actions ``stall_mask`` excludes at each node (by its speed).
    """

    q: torch.Tensor
    q_true: torch.Tensor | None
    seen: torch.Tensor
    best: torch.Tensor
    v: torch.Tensor
    v_true: torch.Tensor | None
    shifted: torch.Tensor
    second: torch.Tensor
    known: torch.Tensor
    banned: torch.Tensor

    @classmethod
    def empty(cls, domain, true_values: bool) -> NodeTables:
        g, m, a = domain.n_goals, domain.n_nodes, N_ACTIONS
        # nodes are in C order with velocity last and every grid has the same velocity nodes: speed = index mod n_v
        dv = domain.spacing.dv
        speed = (torch.arange(m) % (round(MAX_SPEED / dv) + 1)).double() * dv
        return cls(torch.zeros(m, a, g), torch.zeros(m, a, g) if true_values else None,
                   torch.zeros(m, a, dtype=torch.bool), torch.full((m, g), UNKNOWN_ACTION, dtype=torch.uint8),
                   torch.zeros(m, g), torch.zeros(m, g) if true_values else None, torch.full((m, g), float("inf")),
                   torch.full((m, g), float("inf")), torch.zeros(m, dtype=torch.bool), stall_mask(speed))

    NAMES = ("q", "q_true", "seen", "best", "v", "v_true", "shifted", "second", "known")

    def tensors(self) -> dict[str, torch.Tensor]:
        return {k: getattr(self, k) for k in self.NAMES if getattr(self, k) is not None}

    def load(self, t: dict[str, torch.Tensor]) -> None:
        for k in self.NAMES:
            setattr(self, k, t.get(k))

    def step(self, domain, state, tile, goal, forced, epsilon, gen, alpha, cap) -> tuple[object, float]:
        """One batched step of every car: act, simulate, update; returns the transition and the mean |TD error|."""
        n = state.shape[0]
        corners = domain.locate(state, tile)
        costs = torch.zeros(n, N_ACTIONS)
        acting = None if forced is None else forced < 0  # the cars whose action the policy chooses
        if acting is None or bool(acting.any()):
            costs = self.own_costs(_Points.of(corners, acting), goal, n, cap)  # (N, A)
        action = _explore(costs, state[:, 3], epsilon, gen, forced)
        tr = domain.step(state, tile, action)
        done = tr.terminal >= 0
        next_v, next_true, landed_known = self.values(_Points.of(tr.corners, ~done), n, cap)
        end_cost = domain.terminal_cost.float().index_select(0, tr.terminal.clamp(min=0))  # (N, G)
        informed = done | landed_known  # a landing with no known node yet teaches nothing
        target = 1.0 + torch.where(done[:, None], end_cost, next_v).clamp(0.0, cap - 1.0)
        points = _Points.of(corners, informed)
        now = self.taken(points, action, n, cap)
        td, targets = [target - now[0]], [target]  # TD errors and targets, (N, G) each
        if self.q_true is not None:
            target_true = 1.0 + torch.where(done[:, None], 0.0, next_true).clamp(0.0, cap - 1.0)
            td.append(target_true - now[1])
            targets.append(target_true)
        if len(points.node):
            entry = points.node * N_ACTIONS + action.index_select(0, points.point)
            self.update(entry, points.weight, points.point, td, targets, alpha, cap)
        delta = td[0][informed]
        return tr, float(delta.abs().mean()) if delta.numel() else 0.0

    def own_costs(self, points: _Points, goal: torch.Tensor, n: int, cap: float) -> torch.Tensor:
        """``(N, A)`` interpolated action costs of each point's goal ``goal (N,)`` over known corners."""
        _, a, g = self.q.shape
        entry = points.node[:, None] * a + torch.arange(a)  # (K, A)
        values = self.q.view(-1).index_select(0, (entry * g + goal[points.point, None]).view(-1)).view(-1, a)
        kw = points.weight[:, None] * self.seen.view(-1).index_select(0, entry.view(-1)).view(-1, a)
        sums = torch.zeros(n, a).index_add_(0, points.point, values * points.weight[:, None])
        return _normalised(sums, torch.zeros(n, a).index_add_(0, points.point, kw), cap)

    def taken(self, points: _Points, action: torch.Tensor, n: int, cap: float) -> list[torch.Tensor]:
        """``(N, G)`` interpolated ``q`` (and ``q_true``) at the points for their actions ``action (N,)``, over
        known corners."""
        m, a, g = self.q.shape
        entry = points.node * a + action.index_select(0, points.point)
        total = points.total(self.seen.view(-1).index_select(0, entry), n)
        return [_normalised(points.sum(t.view(m * a, g), entry), total, cap) for t in (self.q, self.q_true)
                if t is not None]

    def values(self, points: _Points, n: int, cap: float) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor]:
        """Node values interpolated at the points over known corners: ``(N, G)`` of ``v`` and of ``v_true`` (or
        None), and ``(N,)`` whether the point is known at all."""
        total = points.total(self.known.index_select(0, points.node), n)
        v = _normalised(points.sum(self.v, points.node), total, cap)
        v_true = None if self.v_true is None else _normalised(points.sum(self.v_true, points.node), total, cap)
        return v, v_true, total[:, 0] > KNOWN_WEIGHT

    def update(self, entry: torch.Tensor, weight: torch.Tensor, car: torch.Tensor, td: list[torch.Tensor],
               target: list[torch.Tensor], alpha: float, cap: float) -> None:
        """The reduced update of ``q_learning``'s docstring: contributions ``entry (K,)`` (flat ``node * A +
        action``), weights ``weight (K,)`` and cars ``car (K,)``; ``td`` and ``target`` hold the cars' ``(N, G)``
        TD errors and targets for ``q`` (and ``q_true``)."""
        m, a, g = self.q.shape
        unique, inverse = torch.unique(entry, return_inverse=True)
        total = torch.zeros(len(unique)).index_add_(0, inverse, weight)
        sums = _weighted_sums(torch.cat(td, 1), car, weight, inverse, len(unique))  # (U, G or 2G)
        old = self.seen.view(-1).index_select(0, unique)
        first = (~old).nonzero().squeeze(1)  # unknown entries: the weighted mean of their targets
        if len(first):
            position = torch.full((len(unique),), -1, dtype=torch.long)
            position[first] = torch.arange(len(first))
            k = (~self.seen.view(-1).index_select(0, entry)).nonzero().squeeze(1)
            means = _weighted_sums(torch.cat(target, 1), car[k], weight[k], position[inverse[k]], len(first))
            means /= total[first, None]
        step = (alpha / total.clamp(min=1.0))[:, None]
        written = []
        for j, table in enumerate(t for t in (self.q, self.q_true) if t is not None):
            flat = table.view(m * a, g)
            value = flat.index_select(0, unique).addcmul_(step, sums[:, j * g:(j + 1) * g])
            if len(first):
                value[first] = means[:, j * g:(j + 1) * g]
            value.clamp_(0.0, cap)
            flat.index_copy_(0, unique, value)
            written.append(value)
        self.seen.view(-1)[unique] = True
        self.absorb(unique, written[0], written[1] if len(written) > 1 else None)

    def absorb(self, entry: torch.Tensor, new: torch.Tensor, new_true: torch.Tensor | None) -> None:
        """Bring the node values (``best``, ``v``, ``v_true``, ``shifted``, ``second``, ``known``) up to date after
        entries ``entry (U,)`` (distinct, sorted) took the values ``new (U, G)`` (and ``new_true``). Exact, and
        without reading whole nodes: an entry whose key beats the node's least (ties: the first action) takes
        over as ``a*``; ``a*`` that got cheaper, or dearer but still below ``second``, stays; only where ``a*`` got
        dearer than that bound are the node's actions compared again (``recompute``). A node with several
        updated entries takes them one at a time (rounds)."""
        _, a, g = self.q.shape
        node, action = torch.div(entry, a, rounding_mode="floor"), entry % a
        # round r holds each node's r-th updated entry, so that no node is written twice in one round
        starts = torch.ones_like(node, dtype=torch.bool)
        starts[1:] = node[1:] != node[:-1]
        position = torch.arange(len(node))
        occurrence = position - torch.where(starts, position, 0).cummax(0).values
        redo = []
        for r in range(int(occurrence.max()) + 1 if len(node) else 0):  # rounds: at most the 9 actions
            sel = (occurrence == r).nonzero().squeeze(1) if r or not bool(starts.all()) else None
            n_r = node if sel is None else node.index_select(0, sel)
            a_r = action if sel is None else action.index_select(0, sel)
            value = new if sel is None else new.index_select(0, sel)
            cand = value - ACTION_PREFERENCE.index_select(0, a_r)[:, None]  # (no car takes a banned action)
            cur, best = self.shifted.index_select(0, n_r), self.best.index_select(0, n_r)
            second = self.second.index_select(0, n_r)
            a8 = a_r.to(torch.uint8)[:, None]
            is_best = best == a8
            stays = (cand <= cur) | (cand < second)  # a* updated: still least, unless dearer than the bound
            takes = (cand < cur) | ((cand == cur) & (best > a8))  # another action: the key, then the first, wins
            take = torch.where(is_best, stays, takes)
            redo.append((n_r[:, None] * g + torch.arange(g)).masked_select(is_best & ~stays))
            # the others' least key is at least min(bound, the old a*'s key) after a take-over, else min(bound, cand)
            self.second.index_copy_(0, n_r, torch.where(is_best, second,
                                                         torch.minimum(second, torch.where(take, cur, cand))))
            self.shifted.index_copy_(0, n_r, torch.where(take, cand, cur))
            self.best.index_copy_(0, n_r, torch.where(take, a8, best))
            self.v.index_copy_(0, n_r, torch.where(take, value, self.v.index_select(0, n_r)))
            if new_true is not None:
                fresh = new_true if sel is None else new_true.index_select(0, sel)
                self.v_true.index_copy_(0, n_r, torch.where(take, fresh, self.v_true.index_select(0, n_r)))
            self.known[n_r] = True
        pairs = torch.cat(redo) if redo else node
        if len(pairs):
            self.recompute(torch.unique(pairs))

    def recompute(self, pairs: torch.Tensor) -> None:
        """Compare all actions again at (node, goal) ``pairs (P,)`` (flat ``node * G + goal``)."""
        _, a, g = self.q.shape
        node, goal = torch.div(pairs, g, rounding_mode="floor"), pairs % g
        flat = (node[:, None] * a + torch.arange(a)) * g + goal[:, None]  # (P, A)
        excluded = self.banned.index_select(0, node) | ~self.seen.index_select(0, node)
        rows = self.q.view(-1).index_select(0, flat.view(-1)).view(-1, a)
        keys = (rows - ACTION_PREFERENCE).masked_fill_(excluded, float("inf"))
        shifted, best = keys.min(1)
        self.shifted.view(-1)[pairs] = shifted
        self.second.view(-1)[pairs] = keys.scatter_(1, best[:, None], float("inf")).amin(1)
        self.best.view(-1)[pairs] = best.to(torch.uint8)
        self.v.view(-1)[pairs] = rows.gather(1, best[:, None]).squeeze(1)
        if self.v_true is not None:
            self.v_true.view(-1)[pairs] = self.q_true.view(-1).index_select(0, (node * a + best) * g + goal)

    def result(self, domain, cap: float) -> tuple[torch.Tensor, torch.Tensor | None]:
        """``(G, M, A)`` action costs with ``cap`` at unknown entries, and ``(G, M)`` true costs of the greedy
        action (``cap`` at unknown nodes) or None. The tables are given up on the way (they are as large)."""
        v_true = None
        if self.v_true is not None:
            v_true = self.v_true.t().contiguous().masked_fill_(~self.known[None], cap)
        self.q_true = None
        m, a, g = self.q.shape
        q = torch.empty(g, m, a)
        for start in range(0, m, 256):  # blocks of nodes: a cache-friendly transpose, some 5x faster than one
            q[:, start:start + 256] = self.q[start:start + 256].permute(2, 0, 1)
        self.q = None
        return q.masked_fill_(~self.seen[None], cap), v_true


def _weighted_sums(per_car: torch.Tensor, car: torch.Tensor, weight: torch.Tensor, slot: torch.Tensor,
                   n_slots: int) -> torch.Tensor:
    """``(n_slots, D)``: ``sum_k weight_k per_car[car_k]`` over the contributions ``k`` of each slot ``slot (K,)``."""
    rows = per_car.index_select(0, car).mul_(weight[:, None])
    return torch.zeros(n_slots, per_car.shape[1]).index_add_(0, slot, rows)


def _normalised(sums: torch.Tensor, total: torch.Tensor, cap: float) -> torch.Tensor:
    """Weighted sums over known corners divided by their weight; ``cap`` where they carry (almost) none.

    Known corners that carry (almost) no weight do not make a point known: renormalising them would read the
    value of a far corner (and a floor on the divisor would read a scaled-down one, near zero)."""
    known = total > KNOWN_WEIGHT
    return torch.where(known, sums / torch.where(known, total, 1.0), cap)
