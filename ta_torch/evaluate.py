"""Greedy laps from the start state, their trajectories (SPEC section 6) and lap metrics."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import torch

from ta_torch.domain import TrackDomain
from ta_torch.io import atomic_write_text
from ta_torch.learners.actions import action_costs, greedy
from ta_torch.sim import TrackSim
from ta_torch.track import Track


class Controller(Protocol):
    def reset(self, state: torch.Tensor, tile: torch.Tensor) -> None: ...

    def act(self, state: torch.Tensor, tile: torch.Tensor) -> torch.Tensor: ...


@dataclass
class Lap:
    """One greedy lap: ``states`` has one row more than ``actions``; ``steps`` is None unless finished."""

    track: str
    policy: str
    states: list
    actions: list
    finished: bool

    @property
    def steps(self) -> int | None:
        return len(self.actions) if self.finished else None

    def to_json(self) -> dict:
        return {"track": self.track, "policy": self.policy, "states": self.states, "actions": self.actions,
                "finished": self.finished, "steps": self.steps}

    def save(self, path: Path) -> None:
        atomic_write_text(Path(path), json.dumps(self.to_json()))


def drive(track: Track, controller: Controller, policy: str, max_steps: int) -> Lap:
    """Drive one car greedily from the start state until it finishes or ``max_steps`` pass (a loop over time)."""
    sim = TrackSim(track)
    state, tile = sim.start(1)
    controller.reset(state, tile)
    states = [[*state[0].tolist(), int(tile[0])]]
    actions: list[int] = []
    finished = False
    for _ in range(max_steps):
        action = controller.act(state, tile)
        out = sim.step(state, tile, action)
        state, tile = out.state, out.tile
        actions.append(int(action[0]))
        states.append([*state[0].tolist(), int(tile[0])])
        if bool(out.finished[0]):
            finished = True
            break
    return Lap(track.tiles, policy, states, actions, finished)


class FlatController:
    """Greedy on the flat baseline's interpolated action costs."""

    def __init__(self, domain: TrackDomain, q: torch.Tensor):
        self.domain, self.q = domain, q
        self.sim = TrackSim(domain.track)

    def reset(self, state, tile) -> None:
        return None

    def act(self, state: torch.Tensor, tile: torch.Tensor) -> torch.Tensor:
        corners = self.domain.locate(state, tile)
        costs = action_costs(self.q, corners, torch.zeros_like(tile))
        return greedy(costs, state[:, 3], self.sim.crash_ahead(state, tile))


def _finished_steps(stage: dict | None) -> int | None:
    return stage["steps"] if stage and stage.get("finished") and stage.get("steps") is not None else None


def regret(hrl: dict | None, flat: dict | None) -> float | None:
    """The paper's regret ``(steps_hrl - steps_flat) / steps_hrl`` of two stages' results (SPEC section 6); None
    unless both laps finished."""
    steps_hrl, steps_flat = _finished_steps(hrl), _finished_steps(flat)
    if steps_hrl is None or steps_flat is None:
        return None
    return (steps_hrl - steps_flat) / steps_hrl


def speedup(hrl: dict | None, flat: dict | None) -> float | None:
    """Flat learning CPU seconds over the abstract stage's (SPEC section 6); None when a stage is missing or the
    abstract stage took no measurable time."""
    if hrl is None or flat is None or not hrl.get("cpu_s"):
        return None
    return flat["cpu_s"] / hrl["cpu_s"]


def speedup_end_to_end(hrl: dict | None, flat: dict | None) -> float | None:
    """Flat learning CPU seconds over the HRL stage's abstract stage and lap controller together
    (``flat.cpu_s / (hrl.cpu_s + hrl.controller_cpu_s)``): what ``speedup`` leaves out is the controller, whose
    look-ahead runs options on the track at every tile entry. The controller's own CPU time counts (its choices and
    the options' greedy actions), not the simulator's steps of the lap, which the flat lap takes uncounted too;
    results without it fall back to the whole lap's (``drive_cpu_s``). None when a stage or either HRL time is
    missing, or the two took no measurable time."""
    if hrl is None or flat is None or flat.get("cpu_s") is None:
        return None
    abstract, controller = hrl.get("cpu_s"), hrl.get("controller_cpu_s", hrl.get("drive_cpu_s"))
    if abstract is None or controller is None or not abstract + controller:
        return None
    return flat["cpu_s"] / (abstract + controller)
