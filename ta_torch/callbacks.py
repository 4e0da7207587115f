"""Hydra callbacks of the experiments (``conf/experiment/*.yaml``, under ``hydra.callbacks``).

``LibraryWarmup`` learns (or loads) before the jobs start (``on_multirun_start``) every option library that more than
one job of the sweep reads, and the option model their abstract learner reads, so that parallel jobs load them instead
of each learning them. ``SweepReport`` writes the sweep's report when it ends (``on_multirun_end``,
``report.write_report``).
"""

from __future__ import annotations

import copy
import logging
import time
from collections import defaultdict
from pathlib import Path

import torch
from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf

from ta_torch.errors import exit_on_user_error
from ta_torch.experiment import library_need, obtain_library, obtain_option_model, plan
from ta_torch.option_model import CONTEXTS
from ta_torch.report.write import write_report
from ta_torch.tb import Board, sweep_overrides

log = logging.getLogger("ta_torch.callbacks")


def _sweep_lines(config: DictConfig) -> list[str]:
    return sweep_overrides(OmegaConf.select(config, "hydra.sweeper.params"),
                           OmegaConf.select(config, "hydra.overrides.task"))


def swept_keys(config: DictConfig) -> set[str]:
    """Config keys a sweep varies: ``hydra.sweeper.params`` and the command line's sweep overrides."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    keys = set()
    for override in OverridesParser.create().parse_overrides(_sweep_lines(config)):
        if override.is_sweep_override():
            keys.add(override.get_key_element().lstrip("+~").split("@")[0])
    return keys


def sweep_jobs(config: DictConfig) -> list[list[str]]:
    """The override list of every job of the sweep, in job order, formed as Hydra's basic sweeper forms them (the
    command line's overrides replace ``hydra.sweeper.params`` of the same key)."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser

    overrides = OverridesParser.create().parse_overrides(_sweep_lines(config))
    return BasicSweeper.split_arguments(overrides, None)[0]


def _groups(loader, parent: str = "") -> set[str]:
    """Every config group name the loader knows (``hydra/launcher``, ``track``, ...)."""
    out = set()
    for name in loader.list_groups(parent):
        path = f"{parent}/{name}" if parent else name
        out |= {path} | _groups(loader, path)
    return out


def job_configs(config: DictConfig) -> list[DictConfig]:
    """Every job's config as the launcher composes it (``load_sweep_config``), without the ``hydra`` node.

    Composing is slow (a third of a second each on a busy machine), so jobs that differ only in plain values
    (``seed=3``, ``track.seed=7``) share one composition of their group choices and defaults-list changes, and take
    their values with ``OmegaConf.update``, as Hydra applies them after composing."""
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.override_parser.overrides_parser import OverridesParser

    loader = GlobalHydra.instance().config_loader()
    groups, parser, composed, out = _groups(loader), OverridesParser.create(), {}, []
    for overrides in sweep_jobs(config):
        parsed = parser.parse_overrides(list(overrides))
        structural = [o for o in parsed if o.key_or_group in groups or o.is_add() or o.is_force_add() or o.is_delete()]
        key = tuple(o.input_line for o in structural)
        if key not in composed:
            job = loader.load_sweep_config(config, list(key))
            composed[key] = OmegaConf.create({k: v for k, v in OmegaConf.to_container(job).items() if k != "hydra"})
        job = copy.deepcopy(composed[key])
        for o in parsed:
            if o not in structural and not o.key_or_group.startswith("hydra."):
                OmegaConf.update(job, o.key_or_group, o.value(), merge=True)
        out.append(job)
    return out


class SweepReport(Callback):
    """Write the sweep's report when it ends. ``kind``: auto or one of ``report.KINDS``; ``baseline``: paths of flat
    results for jobs that ran without one (see ``write_report``)."""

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
    """Before the jobs start, learn (or load) every option library that two or more jobs of the sweep read, and the
    option model of every tile context that two or more of them read, so that parallel jobs load them instead of each
    building them (and never race to write one file).

    Which jobs share what is decided from the jobs themselves, not from the names of the swept keys: every job's
    config is composed as the launcher will compose it and its library file and option model settings are computed
    (``experiment.library_need``). A seed sweep of value iteration therefore shares one library (its file name does
    not depend on the seed), while a seed sweep of Q-learning reads one library per seed, each learned here once. A
    library that only one job reads (a coarseness sweep: one partition per job) is left to that job, so the jobs
    learn theirs in parallel. Jobs with ``library.reuse=false`` learn their own. Libraries are learned one after
    another, on every core.
    """

    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        cpu0 = time.process_time()
        sweeper = str(OmegaConf.select(config, "hydra.sweeper._target_", default=""))
        if not sweeper.endswith("BasicSweeper"):
            log.info("library warm-up skipped: it reads the jobs of Hydra's basic sweeper, not %s", sweeper)
            return
        jobs = job_configs(config)
        needs = {}
        for k, job in enumerate(jobs):
            need = exit_on_user_error(library_need, job) if job.library.reuse else None
            if need is not None:
                needs[k] = need
        readers = defaultdict(list)  # library file -> jobs
        model_readers = defaultdict(list)  # (library file, model settings) -> jobs
        for k, need in needs.items():
            readers[need.library_path].append(k)
            if need.model_settings is not None:
                model_readers[(need.library_path, need.model_settings)].append(k)
        shared = {path: ks for path, ks in readers.items() if len(ks) > 1}
        log.info("library warm-up: %d jobs, %d with an HRL stage reading %d libraries (%d shared), in %.1f s CPU",
                 len(jobs), len(needs), len(readers), len(shared), time.process_time() - cpu0)
        if not shared:
            why = ("no job has an HRL stage with library.reuse=true" if not readers else
                   f"each of the {len(readers)} libraries is read by one job only; each job learns its own")
            log.info("library warm-up skipped: %s", why)
            return
        # the warm-up runs alone, before the jobs: it may use every core, whatever threads each job gets
        torch.set_num_threads(max(torch.get_num_threads(), max(jobs[k].threads or 1 for k in needs)))
        for path, ks in shared.items():
            job = copy.deepcopy(jobs[ks[0]])
            job.stages.flat = False  # only the library is needed here
            p = exit_on_user_error(plan, job)
            with Board(None, heartbeat=True) as board:
                library, _, loaded = exit_on_user_error(obtain_library, p, board, reuse=True)
            log.info("library warm-up: %s %s; %d jobs load it", "loaded" if loaded else "learned", path, len(ks))
            for (model_path, settings), model_ks in model_readers.items():
                if model_path != path:
                    continue
                if len(model_ks) < 2:
                    log.info("option model warm-up skipped for %s: one job reads it", settings)
                    continue
                job = copy.deepcopy(jobs[model_ks[0]])
                job.stages.flat = False
                p = exit_on_user_error(plan, job)
                _, model = exit_on_user_error(obtain_option_model, p, library, CONTEXTS)  # the jobs' tracks may use any
                log.info("option model warm-up: built %s, loaded %s (%s); %d jobs read it", model["built"],
                         model["loaded"], model["dir"], len(model_ks))
