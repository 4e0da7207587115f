"""Hydra callbacks of the experiments (``conf/experiment/*.yaml``, under ``hydra.callbacks``).

``LibraryWarmup`` learns (or loads) the option library once before the jobs start (``on_multirun_start``), and the
option model its abstract learner reads, so that parallel jobs of a sweep that all need the same library load it
instead of each learning it. ``SweepReport`` writes the sweep's report when it ends (``on_multirun_end``,
``report.write_report``).
"""

from __future__ import annotations

import logging
from pathlib import Path

import torch
from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf

from ta_torch.errors import exit_on_user_error
from ta_torch.experiment import obtain_library, obtain_option_model, plan
from ta_torch.option_model import CONTEXTS
from ta_torch.report import write_report
from ta_torch.tb import Board

log = logging.getLogger("ta_torch.callbacks")


# Top-level config keys that define an option library (its file name is a hash of them).
LIBRARY_KEYS = ("grid", "partition", "pseudo_reward", "low_level", "library", "seed")


def swept_keys(config: DictConfig) -> set[str]:
    """Config keys a sweep varies: ``hydra.sweeper.params`` and the command line's sweep overrides."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    params = OmegaConf.select(config, "hydra.sweeper.params") or {}
    lines = [f"{k}={v}" for k, v in params.items()] + list(OmegaConf.select(config, "hydra.overrides.task") or [])
    keys = set()
    for override in OverridesParser.create().parse_overrides(lines):
        if override.is_sweep_override():
            keys.add(override.get_key_element().lstrip("+~").split("@")[0])
    return keys


class SweepReport(Callback):
    """Write the sweep's report when it ends. ``kind``: auto, tables, coarseness, transfer or peers; ``baseline``:
    paths of flat results for jobs that ran without one (see ``write_report``)."""

    def __init__(self, kind: str = "auto", baseline: list[str] | None = None):
        self.kind, self.baseline = kind, list(baseline or [])

    def on_multirun_end(self, config: DictConfig, **kwargs) -> None:
        sweep_dir = Path(config.hydra.sweep.dir)
        try:
            path = write_report(sweep_dir, self.kind, self.baseline)
        except Exception:  # the jobs' results are on disk; a report error must not hide them
            log.exception("sweep report failed; rerun: python -m ta_torch.report %s --kind %s", sweep_dir, self.kind)
            return
        log.info("sweep report: %s", path)


class LibraryWarmup(Callback):
    """Before the jobs start, learn (or load) the option library they will all share, and the option model of every
    tile context that their abstract learner reads, so that parallel jobs load them instead of each building them.
    Skipped when the
    sweep varies a key that defines the library (then each job needs its own), when the HRL stage is off, or when
    ``library.reuse`` is false; the option model alone is skipped when the sweep varies ``abstract.*``."""

    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        touched = sorted(k for k in swept_keys(config) if k.split(".")[0] in LIBRARY_KEYS)
        job_cfg = OmegaConf.create({k: v for k, v in OmegaConf.to_container(config).items() if k != "hydra"})
        if touched or not job_cfg.stages.hrl or not job_cfg.library.reuse:
            why = f"the sweep varies {', '.join(touched)}" if touched else "the HRL stage or library reuse is off"
            log.info("library warm-up skipped: %s", why)
            return
        job_cfg.stages.flat = False  # only the library is needed here
        p = exit_on_user_error(plan, job_cfg)
        # the warm-up runs alone, before the jobs: it may use every core, whatever threads each job gets
        torch.set_num_threads(max(torch.get_num_threads(), job_cfg.threads or 1))
        with Board(None, heartbeat=True) as board:
            library, loaded = exit_on_user_error(obtain_library, p, board, reuse=True)
        log.info("library warm-up: %s %s; every job loads it", "loaded" if loaded else "learned", p.library_path)
        if any(k.split(".")[0] == "abstract" for k in swept_keys(config)):
            log.info("option model warm-up skipped: the sweep varies the abstract learner; each job builds its own")
            return
        # every context: the jobs' tracks may use any
        _, model = exit_on_user_error(obtain_option_model, p, library, CONTEXTS)
        if model is not None:
            log.info("option model warm-up: built %s, loaded %s (%s)", model["built"], model["loaded"], model["dir"])
