"""ta_torch: hierarchical reinforcement learning with termination approximation, batched in PyTorch.

The Python API (``ta_torch.api``) is exported here; its names load on first use, so that ``import ta_torch`` (and
every ``python -m ta_torch.<tool>``) stays light::

    import ta_torch as tt
    track = tt.standard_track("m2")
    library = tt.obtain_library("outputs/libraries")
    print(tt.hrl_lap(tt.learn_abstract(track, library)).steps)

See docs/api.md for every name.
"""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version
from typing import TYPE_CHECKING

try:
    __version__ = version("ta_torch")
except PackageNotFoundError:  # run from a checkout that was never installed
    __version__ = "0+unknown"

__all__ = [
    "AbstractDP",
    "AbstractQLearning",
    "AbstractRun",
    "Airports",
    "ControllerSettings",
    "FlatResult",
    "GridSpacing",
    "HRLLap",
    "Lap",
    "OptionLibrary",
    "Partition",
    "PseudoReward",
    "QLearning",
    "Track",
    "ValueIteration",
    "__version__",
    "compose",
    "flat_lap",
    "hrl_lap",
    "learn_abstract",
    "learn_flat",
    "learn_library",
    "load_library",
    "make_track",
    "obtain_library",
    "random_track",
    "run_track",
    "save_library",
    "standard_track",
    "track_overrides",
]

if TYPE_CHECKING:
    from ta_torch.api import (
        AbstractDP,
        AbstractQLearning,
        AbstractRun,
        Airports,
        ControllerSettings,
        FlatResult,
        GridSpacing,
        HRLLap,
        Lap,
        OptionLibrary,
        Partition,
        PseudoReward,
        QLearning,
        Track,
        ValueIteration,
        compose,
        flat_lap,
        hrl_lap,
        learn_abstract,
        learn_flat,
        learn_library,
        load_library,
        make_track,
        obtain_library,
        random_track,
        run_track,
        save_library,
        standard_track,
        track_overrides,
    )


def __getattr__(name: str):
    """The API's names, imported from ``ta_torch.api`` the first time one is asked for (PEP 562)."""
    if name in __all__ and name != "__version__":
        from ta_torch import api  # the package's own top layer, loaded on first use (it imports torch and Hydra)

        return getattr(api, name)
    raise AttributeError(f"module 'ta_torch' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
