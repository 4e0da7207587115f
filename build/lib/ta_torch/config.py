"""Where the Hydra configs live, and the resolver they use.

The configs sit in ``conf/`` at the top of the checkout and are installed with the package as ``ta_torch.conf``
(``pyproject.toml`` maps the folder), so an editable install, ``pip install .`` and a wheel all find them, from
any working directory. ``conf/track/m*.yaml`` name a standard track and read its tiles from
``track.STANDARD_TRACKS`` through the resolver ``${ta_torch.standard_tiles:<name>}``, registered on import.
"""

from __future__ import annotations

from pathlib import Path

from omegaconf import OmegaConf

import ta_torch.conf
from ta_torch.track import standard_track_tiles

CONF_DIR = str(Path(ta_torch.conf.__file__).resolve().parent)

OmegaConf.register_new_resolver("ta_torch.standard_tiles", standard_track_tiles, replace=True)
