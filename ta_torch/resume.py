"""Which runs are already done: a run whose output directory holds a complete ``results.json`` for the same config
is not run again (``resume=true``, the default), so rerunning a killed sweep runs only the jobs that had not ended.

A run's ``results.json`` is written atomically as its last act (``experiment.run``), so one that parses is a run
that ended. It is complete for a config when it holds that config (resolved, as ``experiment.run`` stores it; ``resume`` itself aside), a
result for every stage the config switches on, and the trajectory files those stages save. Anything else (no file,
an unreadable one, another config, a missing trajectory) means the run is done again; what it finds on disk is
only read, never changed. A job that was killed part-way resumes its long stages from their checkpoints
(``checkpoint.py``).
"""

from __future__ import annotations

import json
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

RESULTS = "results.json"


def _stage_files(config: dict) -> dict[str, list[str]]:
    """The trajectory files (relative to the output directory) each switched-on stage of ``config`` writes."""
    stages = config.get("stages", {})
    files = {stage: [f"trajectories/{stage}.json"] for stage in ("flat", "hrl") if stages.get(stage)}
    if stages.get("peer"):
        files["peer"] = []  # the peer stage's files are named by its agent and seeds; its result is the record
    return files


def _same_run(recorded: dict, config: dict) -> bool:
    """Whether two configs define the same run: equal but for ``resume`` (how to treat a finished run is not part of
    what it computes)."""
    def strip(c: dict) -> dict:
        return {k: v for k, v in c.items() if k != "resume"}

    return isinstance(recorded, dict) and strip(recorded) == strip(config)


def config_record(cfg: DictConfig) -> dict:
    """The config as ``results.json`` records it: resolved, and through JSON (tuples become lists)."""
    return json.loads(json.dumps(OmegaConf.to_container(cfg, resolve=True)))


def completed_results(out_dir: Path | str, cfg: DictConfig) -> dict | None:
    """The results of a run of ``cfg`` that already ended in ``out_dir``, or None when it must be run.

    Args:
        out_dir: the run's output directory.
        cfg: the run's config (the task config, without Hydra's own node).
    """
    out_dir = Path(out_dir)
    try:
        results = json.loads((out_dir / RESULTS).read_text())
    except (OSError, ValueError):  # no file, or one that is not JSON (never a half-written one: it is atomic)
        return None
    if not isinstance(results, dict) or not _same_run(results.get("config"), config_record(cfg)):
        return None
    for stage, files in _stage_files(results["config"]).items():
        if stage not in results or not all((out_dir / f).is_file() for f in files):
            return None
    return results
