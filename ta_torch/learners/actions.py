"""The low-level learners' action choice: the near-tie preference, the cost cap, greedy actions with the stall rule."""

from __future__ import annotations

import torch

from ta_torch.domain import ACTIONS, stall_mask
from ta_torch.grid import Corners, interpolate

# Near-ties between actions are broken toward speeding up, then toward going straight, never by action
# order: an option is indifferent to how it crosses its exit edge as long as it takes as few steps, and
# argmin's first-index rule (action 0: turn right and slow down) would make options needlessly slow.
ACTION_PREFERENCE = (1e-3 * (ACTIONS % 3) + 5e-4 * (ACTIONS // 3 == 1)).float()

# A cost no real path reaches: nodes that cannot reach a terminal, and options cut off at the step limit.
DEFAULT_CAP = 1.0e4


def action_costs(q: torch.Tensor, corners: Corners, goal: torch.Tensor | None = None) -> torch.Tensor:
    """Interpolated action costs: ``(N, A)`` for per-car goals ``goal (N,)``, else ``(G, N, A)``."""
    return interpolate(q, corners, goal)


def greedy(costs: torch.Tensor, speed: torch.Tensor, crash_ahead: torch.Tensor | None = None) -> torch.Tensor:
    """Greedy actions ``(..., N)`` from costs ``(..., N, A)``, never staying stopped at zero speed (``stall_mask``:
    standing still, and speeding up straight on where ``crash_ahead (N,)`` says that crashes)."""
    masked = costs.masked_fill(stall_mask(speed, crash_ahead), float("inf"))
    # min's indices: argmin's (the first minimum, documented for both), some 1.5x faster on CPU
    return (masked - ACTION_PREFERENCE.to(costs.dtype)).min(-1).indices


def node_stall_mask(domain) -> torch.Tensor:
    """``(1, M, A)``: ``stall_mask`` at a domain's M grid nodes (a zero-speed node may not keep speed zero)."""
    speed = torch.zeros(domain.n_nodes, dtype=torch.float64)
    for block in domain.blocks():
        speed[block.nodes] = block.state[:, 3]
    return stall_mask(speed)[None]
