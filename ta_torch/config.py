"""Where the Hydra configs live, and the resolver they use.

The configs sit in ``conf/`` at the top of the checkout and are installed with the package as ``ta_torch.conf``
(``pyproject.toml`` maps the folder), so an editable install, ``pip install .`` and a wheel all find them, from
any working directory. ``conf/track/m*.yaml`` name a standard track and read its tiles from
``track.STANDARD_TRACKS`` through the resolver ``${ta_torch.standard_tiles:<name>}``; ``conf/track/random.yaml`` draws
its tiles through ``${ta_torch.random_tiles:<n_tiles>,<seed>,<closed>}`` (``random_tracks.random_tiles``, cached: the
config reads the tiles more than once). Both are registered on import.
"""

from __future__ import annotations

import functools
from importlib.resources import files
from pathlib import Path

from omegaconf import OmegaConf

from ta_torch.random_tracks import random_tiles
from ta_torch.track import standard_track_tiles

CONF_DIR = str(Path(str(files("ta_torch.conf"))).resolve())  # a resource folder, found without importing it

OmegaConf.register_new_resolver("ta_torch.standard_tiles", standard_track_tiles, replace=True)


@functools.lru_cache(maxsize=256)
def cached_random_tiles(n_tiles: int, seed: int, closed: bool | None = None) -> str:
    """``random_tracks.random_tiles``, cached (a module-level name, so that Hydra's launchers can pickle the
    resolver)."""
    return random_tiles(n_tiles, seed, closed)


OmegaConf.register_new_resolver("ta_torch.random_tiles", cached_random_tiles, replace=True)
