"""The scalar pure-Python reference of the SPEC racecar, for parity tests and for checking exported laps.

The implementation lives in ``ta_torch.reference`` (so that ``ta_torch.bench`` can time it); this module
re-exports it for the tests. Use ``replay_trajectory(json.load(f))`` to check an exported lap step by step:
it returns ``None`` or the first ``Mismatch(step, reason)``.
"""

from __future__ import annotations

from ta_torch.reference import (
    ADVANCE,
    CRASH,
    FINISH,
    STAY,
    TOL,
    Mismatch,
    OptionStep,
    RefTrack,
    Step,
    beyond_exit,
    exit_coords,
    heading_of,
    inside,
    option_step,
    replay_trajectory,
    step,
)

__all__ = [
    "ADVANCE", "CRASH", "FINISH", "STAY", "TOL", "Mismatch", "OptionStep", "RefTrack", "Step", "beyond_exit",
    "exit_coords", "heading_of", "inside", "option_step", "replay_trajectory", "step",
]
