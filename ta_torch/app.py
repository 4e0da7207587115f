"""The Hydra application ``ta-torch``: a thin ``@hydra.main`` around ``experiment.run(cfg, out_dir)``.

A known user error (``errors.UserError``: a config value, a track, a partition, a file that does not match the
run, a memory budget) prints one line, ``ta-torch: error: <message>``, on stderr and exits with status 2; a bug
keeps its traceback. In a multirun each job's error is left to Hydra, which reports it per job.
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from ta_torch.config import CONF_DIR
from ta_torch.errors import exit_on_user_error
from ta_torch.experiment import plan, run

__all__ = ["CONF_DIR", "main", "plan", "run"]


def _summary(results: dict) -> dict:
    summary = {k: results[k] for k in ("regret", "speedup") if k in results}
    for stage in ("flat", "hrl", "peer"):
        if stage in results:
            summary[stage] = {k: results[stage][k] for k in ("steps", "finished", "cpu_s")}
    return summary


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="config")
def main(cfg: DictConfig) -> None:
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    hydra_cfg = HydraConfig.get()
    out_dir = hydra_cfg.runtime.output_dir
    if hydra_cfg.mode == RunMode.MULTIRUN:
        results = run(cfg, out_dir)
    else:
        results = exit_on_user_error(run, cfg, out_dir)
    print(_summary(results))


if __name__ == "__main__":
    main()
