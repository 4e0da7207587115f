"""One run of the stages a config switches on: ``plan(cfg)`` validates everything, ``run(cfg, out_dir)`` runs.

A run validates the whole config first (track, grid, partition, learners, memory), then learns and evaluates
the stages that are switched on, and writes ``results.json``, ``trajectories/*.json`` and TensorBoard events
into its output directory (SPEC section 7). ``ta_torch.app`` is the Hydra application around ``run``.
"""

from __future__ import annotations

import hashlib
import json
import logging
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import InterpolationResolutionError

import ta_torch.config  # noqa: F401 - registers the configs' resolver
import ta_torch.fused as fused
import ta_torch.progress as progress
import ta_torch.stages as stages
from ta_torch.abstract.base import AbstractLearner, check_failure_cost
from ta_torch.checkpoint import FORMAT_VERSION as CHECKPOINT_FORMAT
from ta_torch.checkpoint import Checkpoint
from ta_torch.domain import GridSpacing
from ta_torch.errors import ConfigError, UserError, check_positive_int
from ta_torch.evaluate import regret, speedup, speedup_end_to_end
from ta_torch.io import atomic_write_json
from ta_torch.memory import check_memory
from ta_torch.partition import Partition, PseudoReward
from ta_torch.peak_memory import PeakRSS
from ta_torch.policy import ControllerSettings
from ta_torch.resume import completed_results
from ta_torch.sim import DYNAMICS_VERSION
from ta_torch.stages import ObtainedLibrary, flat_lap, hrl_lap, learn_abstract, learn_flat
from ta_torch.tb import Board, job_hparams
from ta_torch.track import STANDARD_TRACKS, Track, make_track

log = logging.getLogger("ta_torch")
STAGES = ("flat", "hrl", "peer")


@dataclass
class Plan:
    """Everything a run needs, built and checked before any heavy work."""

    track: Track
    spacing: GridSpacing
    partition: Partition
    pseudo: PseudoReward
    low_level: object
    abstract: AbstractLearner | None
    library_path: Path | None
    max_steps: int
    controller: ControllerSettings
    peer: object | None = None


def _instantiate(cfg: DictConfig, group: str, choices: str):
    node = cfg.get(group)
    if node is None or "_target_" not in node:
        raise ConfigError(f"config group {group!r} is missing or has no _target_; choose one of {choices}")
    try:
        return instantiate(node)
    except Exception as err:  # noqa: BLE001 - Hydra wraps the constructor's own error; surface its message
        cause = err.__cause__ or err
        if isinstance(cause, ImportError):  # a _target_ that names no class
            raise ConfigError(f"{group}._target_={node['_target_']!r} cannot be imported; "
                              f"choose one of {choices} ({group}=<name>)") from None
        if isinstance(cause, UserError):  # the constructor's own check: its message names the key
            raise cause from None
        raise ConfigError(f"{group}: {cause}") from None


def _tiles(cfg: DictConfig) -> str:
    try:
        return cfg.track.tiles
    except InterpolationResolutionError as err:  # a resolver's error: an unknown track.name, a random track's keys
        cause = err
        while cause is not None and not isinstance(cause, UserError):
            cause = cause.__cause__ or cause.__context__
        message = str(cause) if cause is not None else str(err).split("resolving interpolation: ", 1)[-1]
        raise ConfigError(f"track.tiles: {message}".splitlines()[0]) from None


def _track_name(t: DictConfig, tiles: str) -> str:
    """The standard name when the tiles are that track's, a random track's name (``conf/track/random.yaml``), else
    the tile string."""
    if STANDARD_TRACKS.get(t.name) == tiles or "n_tiles" in t:
        return t.name
    return tiles


def plan(cfg: DictConfig) -> Plan:
    """Validate the config and build the run's objects (no learning yet)."""
    t = cfg.track
    tiles = _tiles(cfg)
    track = make_track(tiles, tuple(t.start), t.closed, name=_track_name(t, tiles))
    spacing = GridSpacing(**cfg.grid)
    pseudo = PseudoReward(**cfg.pseudo_reward)
    partition = _instantiate(cfg, "partition", "paper, single, or partition.n_u=.. n_h=.. n_v=..")
    low_level = _instantiate(cfg, "low_level", "value_iteration, qlearning")
    stages = cfg.stages
    for key in stages:
        if key not in STAGES:
            raise ConfigError(f"stages.{key} is not a stage; the stages are {', '.join(STAGES)}")
    if not any(stages.get(stage, False) for stage in STAGES):
        raise ConfigError("stages.flat, stages.hrl and stages.peer are all false: nothing to run (in an experiment, "
                          "method=flat, flat_qlearning, dp, dp_simulated, qlearning, dqn or ppo chooses the stages of "
                          "each job)")
    abstract = _instantiate(cfg, "abstract", "qlearning, dp") if stages.hrl else None
    if abstract is not None:
        check_failure_cost(abstract, track.n_tiles)
    peer = _instantiate(cfg, "peer", "dqn, ppo") if stages.get("peer", False) else None
    max_steps = check_positive_int("eval.max_steps", OmegaConf.select(cfg, "eval.max_steps"))
    if cfg.threads is not None:
        check_positive_int("threads", cfg.threads)
    resume = OmegaConf.select(cfg, "resume", default=True)
    if not isinstance(resume, bool):
        raise ConfigError(f"resume={resume!r}: must be true or false")
    library_path = _library_path(cfg, spacing, partition, pseudo, low_level) if stages.hrl else None
    check_memory(track if stages.flat else None, spacing, partition if stages.hrl else None,
                 learner=low_level, abstract=abstract, hrl_track=track)
    controller = ControllerSettings(**OmegaConf.select(cfg, "controller", default={}))
    return Plan(track, spacing, partition, pseudo, low_level, abstract, library_path, max_steps, controller, peer)


def _library_path(cfg: DictConfig, spacing: GridSpacing, partition: Partition, pseudo: PseudoReward,
                  low_level) -> Path:
    """``library.path``, or the file in ``library.dir`` named by a hash of what defines the library."""
    if cfg.library.path:
        return Path(cfg.library.path)
    return stages.library_path(cfg.library.dir, spacing, partition, pseudo, low_level)


@dataclass(frozen=True)
class LibraryNeed:
    """What a job's HRL stage reads that other jobs may share: its option library file and the settings of the
    stored option model its abstract learner reads (None: it reads none)."""

    library_path: Path
    model_settings: object | None


def library_need(cfg: DictConfig) -> LibraryNeed | None:
    """The ``LibraryNeed`` of a job's config, None when its HRL stage is off; cheap (the track is not built).

    Jobs whose needs are equal share the library (and the option model): the file name is a hash of everything that
    defines the library, so a key that does not change it (value iteration's library has no seed) leaves it shared.
    """
    if not cfg.stages.hrl:
        return None
    spacing = GridSpacing(**cfg.grid)
    pseudo = PseudoReward(**cfg.pseudo_reward)
    partition = _instantiate(cfg, "partition", "paper, single, or partition.n_u=.. n_h=.. n_v=..")
    low_level = _instantiate(cfg, "low_level", "value_iteration, qlearning")
    abstract = _instantiate(cfg, "abstract", "qlearning, dp")
    return LibraryNeed(_library_path(cfg, spacing, partition, pseudo, low_level), abstract.model_settings)


def _checkpoint(cfg: DictConfig, name: str, key: dict) -> Checkpoint:
    """The checkpoint of a stage: a file named by a hash of what defines its result (see ``checkpoint.py``)."""
    if not OmegaConf.select(cfg, "checkpoint.enabled", default=False):
        return Checkpoint(None)
    key = {**key, "store": [CHECKPOINT_FORMAT, DYNAMICS_VERSION]}  # a new format or simulator: a new file name
    digest = hashlib.sha256(json.dumps(key, sort_keys=True, default=str).encode()).hexdigest()[:12]
    return Checkpoint(Path(cfg.checkpoint.dir) / f"{name}-{digest}.safetensors", float(cfg.checkpoint.every_s),
                      digest, resume=bool(OmegaConf.select(cfg, "resume", default=True)))


def _log_lap(board: Board, stage: str, lap) -> None:
    """A finished lap's steps, and whether it finished: an unfinished lap is never logged as a number of steps."""
    board.scalar(f"{stage}/lap_finished", float(lap.finished), 0)
    if lap.finished:
        board.scalar(f"{stage}/lap_steps", lap.steps, 0)


def run_flat(p: Plan, board: Board, out_dir: Path, checkpoint: Checkpoint | None = None) -> dict:
    flat = learn_flat(p.track, p.spacing, p.low_level, log=board.scalar_fn("flat"), checkpoint=checkpoint)
    lap = flat_lap(flat, p.max_steps)
    lap.save(out_dir / "trajectories" / "flat.json")
    _log_lap(board, "flat", lap)
    q_bytes = flat.q.numel() * flat.q.element_size()
    log.info("flat: %s in %.1f s CPU (%d nodes, Q %.0f MiB)", lap.steps if lap.finished else "not finished",
             flat.cpu_s, flat.domain.n_nodes, q_bytes / 2**20)
    return {"steps": lap.steps, "finished": lap.finished, "cpu_s": flat.cpu_s, "wall_s": flat.wall_s,
            "learner": flat.learner, "nodes": flat.domain.n_nodes, "q_mib": q_bytes / 2**20, **flat.stats}


def obtain_library(p: Plan, board: Board, reuse: bool, checkpoint: Checkpoint | None = None) -> ObtainedLibrary:
    """Load the run's option library if a matching one exists, else learn it and save it atomically."""
    return stages.obtain_library(p.library_path, p.spacing, p.partition, p.pseudo, p.low_level, reuse,
                                 log=board.scalar_fn("library"), checkpoint=checkpoint)


def obtain_option_model(p: Plan, library, contexts=None):
    """The stored option model the abstract learner reads, for the track's contexts or the given ones: loaded from
    beside the library, or built and saved. ``(None, None)`` for a learner that reads none."""
    return stages.option_model(p.track, library, p.abstract, p.library_path, contexts)


def run_hrl(p: Plan, board: Board, out_dir: Path, reuse: bool, checkpoint: Checkpoint | None = None) -> dict:
    library, _, loaded = obtain_library(p, board, reuse, checkpoint)
    run = learn_abstract(p.track, library, p.abstract, p.library_path, log=board.scalar_fn("abstract", defer=True))
    board.flush()
    lap = hrl_lap(run, p.controller, p.max_steps)
    lap.save(out_dir / "trajectories" / "hrl.json")
    _log_lap(board, "hrl", lap)
    log.info("hrl: %s, abstract stage %.2f s CPU", lap.steps if lap.finished else "not finished", run.cpu_s)
    return {
        "steps": lap.steps, "finished": lap.finished, "cpu_s": run.cpu_s, "wall_s": run.wall_s,
        "abstract": {**p.abstract.describe(), **run.result.stats},
        "library": {"path": str(p.library_path), "loaded": loaded, "cpu_s": library.stats.get("cpu_s"),
                    "wall_s": library.stats.get("wall_s"), "bytes": p.library_path.stat().st_size,
                    "read": run.read_s, "stats": library.stats},
        **({"option_model": run.model_info} if run.model_info is not None else {}),
        "drive_cpu_s": lap.cpu_s, "controller_cpu_s": lap.controller_cpu_s, "drive_read_s": lap.read_s,
        "fused": {"available": fused.available(), "warm_up_s": run.warm_up_s},
        "controller": asdict(p.controller),
        "partition": p.partition.name, "options": lap.options, "option_cutoffs": lap.cutoffs,
        "decisions": lap.decisions.to_json(),
    }


def run(cfg: DictConfig, out_dir: Path | str) -> dict:
    """Run the stages of ``cfg``; write results.json, trajectories and TensorBoard events into ``out_dir``.

    With ``resume=true`` (the default) a run that already ended in ``out_dir`` with the same config is not run again:
    its results are returned as they are, with ``"reused": True`` (``resume.completed_results``); a run killed
    part-way resumes its long stages from their checkpoints. ``resume=false`` runs everything afresh."""
    out_dir = Path(out_dir)
    p = plan(cfg)
    if OmegaConf.select(cfg, "resume", default=True):
        done = completed_results(out_dir, cfg)
        if done is not None:  # this run ended before (a sweep run again): its files are left as they are
            log.info("%s is complete for this config: not run again (resume=false runs it again)",
                     out_dir / "results.json")
            return {**done, "reused": True}
    try:
        progress.configure(OmegaConf.select(cfg, "progress.every_s", default=progress.DEFAULT_EVERY_S))
    except ValueError as err:
        raise ConfigError(str(err)) from None
    if cfg.threads is not None:
        torch.set_num_threads(cfg.threads)
    out_dir.mkdir(parents=True, exist_ok=True)
    results: dict = {"track": p.track.tiles}
    with Board(out_dir if cfg.tensorboard else None, heartbeat=True) as board:
        if cfg.stages.flat:
            with progress.scope("flat"):
                key = {"track": [p.track.tiles, list(cfg.track.start)], "grid": dict(cfg.grid),
                       "learner": p.low_level.describe(), "threads": cfg.threads}
                with PeakRSS() as peak:
                    results["flat"] = run_flat(p, board, out_dir, _checkpoint(cfg, "flat", key))
                results["flat"].update(peak.summary())
        if cfg.stages.hrl:
            with progress.scope("hrl"):
                lib_ckpt = _checkpoint(cfg, Path(p.library_path.name).stem, {"library": str(p.library_path.name),
                                                                               "threads": cfg.threads})
                with PeakRSS() as peak:
                    results["hrl"] = run_hrl(p, board, out_dir, cfg.library.reuse, lib_ckpt)
                results["hrl"].update(peak.summary())
        if p.peer is not None:
            from ta_torch.peers import run_peer  # stable-baselines3 only where the stage runs

            with progress.scope("peer"):
                results["peer"] = run_peer(p.peer, p.track, out_dir, p.max_steps, board.scalar_fn("peer"))
        if cfg.stages.flat and cfg.stages.hrl:
            results["regret"] = regret(results["hrl"], results["flat"])
            results["speedup"] = speedup(results["hrl"], results["flat"])
            results["speedup_end_to_end"] = speedup_end_to_end(results["hrl"], results["flat"])
        if OmegaConf.select(cfg, "figures", default=False):
            from ta_torch.plots import save_figures  # matplotlib is imported only when figures are asked for

            laps = {stage: json.loads((out_dir / "trajectories" / f"{stage}.json").read_text())
                    for stage in ("flat", "hrl") if stage in results}
            decisions = results["hrl"]["decisions"] if "hrl" in results else None
            for name, fig in save_figures(p.track, laps, out_dir, decisions).items():
                board.figure(f"figures/{name}", fig)
        results["config"] = OmegaConf.to_container(cfg, resolve=True)
        board.final(results, *job_hparams(cfg, out_dir))
    atomic_write_json(out_dir / "results.json", results)
    return results
