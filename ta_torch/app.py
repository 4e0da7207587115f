"""The Hydra application ``ta-torch``: a thin ``@hydra.main`` around a testable ``run(cfg, out_dir)``.

A run validates the whole config first (track, grid, partition, learners, memory), then learns and
evaluates the stages that are switched on, and writes ``results.json``, ``trajectories/*.json`` and
TensorBoard events into its output directory (SPEC section 7).
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import hydra
import torch
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from ta_torch.abstract import HRLController
from ta_torch.abstract_dp import AbstractDP
from ta_torch.checkpoint import Checkpoint
from ta_torch.domain import GridSpacing, TrackDomain
from ta_torch.evaluate import FlatController, drive, regret
from ta_torch.io import atomic_write_json
from ta_torch.library import defining_metadata, library_name, load_library, save_library
from ta_torch.memory import check_memory
from ta_torch.option_model import model_dir, obtain_model, track_contexts
from ta_torch.options import learn_library
from ta_torch.partition import Partition, PseudoReward
from ta_torch.tb import Board
from ta_torch.track import STANDARD_TRACKS, Track, make_track

log = logging.getLogger("ta_torch")


class ConfigError(ValueError):
    """A config value that cannot run; the message names the key and what would be accepted."""


@dataclass
class Plan:
    """Everything a run needs, built and checked before any heavy work."""

    track: Track
    spacing: GridSpacing
    partition: Partition
    pseudo: PseudoReward
    low_level: object
    abstract: object | None
    library_path: Path | None
    max_steps: int


def _positive_int(cfg: DictConfig, key: str) -> int:
    value = OmegaConf.select(cfg, key)
    if not isinstance(value, int) or isinstance(value, bool) or value < 1:
        raise ConfigError(f"{key} must be a positive integer; got {value!r}")
    return value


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
        raise ConfigError(f"{group}: {cause}") from None


def plan(cfg: DictConfig) -> Plan:
    """Validate the config and build the run's objects (no learning yet)."""
    t = cfg.track
    tiles = t.tiles
    name = t.name if STANDARD_TRACKS.get(t.name) == tiles else tiles
    track = make_track(tiles, tuple(t.start), t.closed, name=name)
    spacing = GridSpacing(**cfg.grid)
    pseudo = PseudoReward(**cfg.pseudo_reward)
    partition = _instantiate(cfg, "partition", "paper, single, or partition.n_u=.. n_h=.. n_v=..")
    low_level = _instantiate(cfg, "low_level", "value_iteration, qlearning")
    stages = cfg.stages
    for key in stages:
        if key not in ("flat", "hrl"):
            raise ConfigError(f"stages.{key} is not a stage; the stages are flat and hrl")
    abstract = _instantiate(cfg, "abstract", "qlearning, dp") if stages.hrl else None
    max_steps = _positive_int(cfg, "eval.max_steps")
    if cfg.threads is not None:
        _positive_int(cfg, "threads")
    library_path = None
    if stages.hrl:
        meta = defining_metadata(spacing, partition, pseudo, low_level.describe())
        library_path = Path(cfg.library.path) if cfg.library.path else Path(cfg.library.dir) / library_name(meta)
    check_memory(track if stages.flat else None, spacing, partition if stages.hrl else None,
                 learner=low_level, abstract=abstract)
    return Plan(track, spacing, partition, pseudo, low_level, abstract, library_path, max_steps)


def _timed(fn):
    cpu0, wall0 = time.process_time(), time.perf_counter()
    out = fn()
    return out, {"cpu_s": time.process_time() - cpu0, "wall_s": time.perf_counter() - wall0}


def _check_finite(stage: str, *tensors: torch.Tensor) -> None:
    for t in tensors:
        if t is not None and not bool(torch.isfinite(t).all()):
            raise FloatingPointError(f"stage {stage!r} produced NaN or infinite values; the run stops here "
                                     "(lower the learning rate or check the grid and pseudo-reward settings)")


def _checkpoint(cfg: DictConfig, name: str, key: dict) -> Checkpoint:
    """The checkpoint of a stage, named by a hash of what defines its result (see ``checkpoint.py``)."""
    if not OmegaConf.select(cfg, "checkpoint.enabled", default=False):
        return Checkpoint(None)
    digest = hashlib.sha256(json.dumps(key, sort_keys=True, default=str).encode()).hexdigest()[:12]
    return Checkpoint(Path(cfg.checkpoint.dir) / f"{name}-{digest}.safetensors", float(cfg.checkpoint.every_s),
                      digest)


def run_flat(p: Plan, board: Board, out_dir: Path, checkpoint: Checkpoint | None = None) -> dict:
    domain = TrackDomain(p.track, p.spacing)
    result, times = _timed(lambda: p.low_level.learn(domain, log=board.scalar_fn("flat"), checkpoint=checkpoint))
    _check_finite("flat", result.q)
    lap = drive(p.track, FlatController(domain, result.q), "flat", p.max_steps)
    lap.save(out_dir / "trajectories" / "flat.json")
    board.scalar("flat/lap_steps", lap.steps if lap.finished else -1, 0)
    q_bytes = result.q.numel() * result.q.element_size()
    log.info("flat: %s in %.1f s CPU (%d nodes, Q %.0f MiB)", lap.steps if lap.finished else "not finished",
             times["cpu_s"], domain.n_nodes, q_bytes / 2**20)
    return {"steps": lap.steps, "finished": lap.finished, **times, "learner": p.low_level.describe(),
            "nodes": domain.n_nodes, "q_mib": q_bytes / 2**20, **result.stats}


def obtain_library(p: Plan, board: Board, reuse: bool, checkpoint: Checkpoint | None = None):
    """Load the run's option library if a matching one exists, else learn it and save it atomically."""
    path = p.library_path
    if reuse and path.exists():
        lib = load_library(path, p.spacing, p.partition, p.pseudo, p.low_level.describe())
        log.info("option library: loaded %s (learned in %.1f s CPU)", path, lib.stats.get("cpu_s", float("nan")))
        return lib, True
    lib = learn_library(p.spacing, p.partition, p.pseudo, p.low_level, log=board.scalar_fn("library"),
                        checkpoint=checkpoint)
    for kind, opts in lib.sets.items():
        _check_finite(f"option library ({kind})", opts.q, opts.v_true)
    save_library(lib, path)
    log.info("option library: learned in %.1f s CPU, saved to %s", lib.stats["cpu_s"], path)
    return lib, False


def obtain_option_model(p: Plan, library, contexts=None):
    """The DP learner's outcome tables for the track's contexts (``option_model``): loaded from beside the library,
    or built and saved. ``(None, None)`` for learners that use none."""
    if not isinstance(p.abstract, AbstractDP) or not p.abstract.precompute:
        return None, None
    settings = p.abstract.model_settings
    contexts = track_contexts(p.track.tiles) if contexts is None else contexts
    return obtain_model(model_dir(p.library_path, library, settings), library, settings, contexts, log.info)


def run_hrl(p: Plan, board: Board, out_dir: Path, reuse: bool, checkpoint: Checkpoint | None = None) -> dict:
    library, loaded = obtain_library(p, board, reuse, checkpoint)
    model, model_info = obtain_option_model(p, library)
    extra = {} if model is None else {"model": model}
    policy, times = _timed(lambda: p.abstract.learn(p.track, library, log=board.scalar_fn("abstract"), **extra))
    _check_finite("abstract", policy.completion)
    controller = HRLController(policy, getattr(p.abstract, "option_step_limit", 100))
    lap = drive(p.track, controller, "hrl", p.max_steps)
    lap.save(out_dir / "trajectories" / "hrl.json")
    board.scalar("hrl/lap_steps", lap.steps if lap.finished else -1, 0)
    log.info("hrl: %s, abstract stage %.2f s CPU", lap.steps if lap.finished else "not finished", times["cpu_s"])
    return {
        "steps": lap.steps, "finished": lap.finished, **times,
        "abstract": {**p.abstract.describe(), **getattr(p.abstract, "stats", {})},
        "library": {"path": str(p.library_path), "loaded": loaded, "cpu_s": library.stats.get("cpu_s"),
                    "wall_s": library.stats.get("wall_s"), "stats": library.stats},
        **({"option_model": model_info} if model_info is not None else {}),
        "partition": p.partition.name, "options": controller.goals, "option_cutoffs": controller.cutoffs,
    }


def run(cfg: DictConfig, out_dir: Path | str) -> dict:
    """Run the stages of ``cfg``; write results.json, trajectories and TensorBoard events into ``out_dir``."""
    from ta_torch import progress

    out_dir = Path(out_dir)
    p = plan(cfg)
    try:
        progress.configure(OmegaConf.select(cfg, "progress.every_s", default=progress.DEFAULT_EVERY_S))
    except ValueError as err:
        raise ConfigError(str(err)) from None
    if cfg.threads is not None:
        torch.set_num_threads(_positive_int(cfg, "threads"))
    out_dir.mkdir(parents=True, exist_ok=True)
    results: dict = {"track": p.track.tiles}
    with Board(out_dir if cfg.tensorboard else None, heartbeat=True) as board:
        if cfg.stages.flat:
            with progress.scope("flat"):
                key = {"track": [p.track.tiles, list(cfg.track.start)], "grid": dict(cfg.grid),
                       "learner": p.low_level.describe(), "threads": cfg.threads}
                results["flat"] = run_flat(p, board, out_dir, _checkpoint(cfg, "flat", key))
        if cfg.stages.hrl:
            with progress.scope("hrl"):
                lib_ckpt = _checkpoint(cfg, Path(p.library_path.name).stem, {"library": str(p.library_path.name),
                                                                               "threads": cfg.threads})
                results["hrl"] = run_hrl(p, board, out_dir, cfg.library.reuse, lib_ckpt)
        if cfg.stages.flat and cfg.stages.hrl:
            results["regret"] = regret(results["hrl"]["steps"], results["flat"]["steps"])
            abstract_cpu = results["hrl"]["cpu_s"]
            results["speedup"] = results["flat"]["cpu_s"] / abstract_cpu if abstract_cpu > 0 else None
        if OmegaConf.select(cfg, "figures", default=False):
            from ta_torch.plots import save_figures  # matplotlib is imported only when figures are asked for

            laps = {stage: json.loads((out_dir / "trajectories" / f"{stage}.json").read_text())
                    for stage in ("flat", "hrl") if stage in results}
            for name, fig in save_figures(p.track, laps, out_dir).items():
                board.figure(f"figures/{name}", fig)
        results["config"] = OmegaConf.to_container(cfg, resolve=True)
        board.final(results)
    atomic_write_json(out_dir / "results.json", results)
    return results


CONF_DIR = str(Path(__file__).resolve().parents[1] / "conf")  # the checkout's conf/ (installed editable)


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="config")
def main(cfg: DictConfig) -> None:
    from hydra.core.hydra_config import HydraConfig

    results = run(cfg, HydraConfig.get().runtime.output_dir)
    summary = {k: results[k] for k in ("regret", "speedup") if k in results}
    for stage in ("flat", "hrl"):
        if stage in results:
            summary[stage] = {k: results[stage][k] for k in ("steps", "finished", "cpu_s")}
    print(summary)


if __name__ == "__main__":
    main()
