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

__all__ = ["CONF_DIR", "main", "plan", "run", "summary"]


def _lap(result: dict) -> str:
    return f"{result['steps']} steps" if result.get("finished") else "not finished"


def summary(results: dict, out_dir: str) -> str:
    """What a run prints at its end: each stage's lap and learning CPU, the regret, the speed-up and the speed-up end
    to end (the lap controller's CPU counted with the abstract stage's), and where its outputs are. ``results`` as
    ``experiment.run`` returns them."""
    lines = [f"ta-torch: {results.get('track', '?')}"
             + (" (complete before: not run again; resume=false runs it again)" if results.get("reused") else "")]
    if "flat" in results:
        lines.append(f"  flat  lap {_lap(results['flat'])}, learned in {results['flat']['cpu_s']:.1f} s CPU")
    if "hrl" in results:
        hrl = results["hrl"]
        lines.append(f"  hrl   lap {_lap(hrl)}, abstract stage {hrl['cpu_s']:.2f} s CPU, "
                     f"lap controller {hrl.get('controller_cpu_s', hrl.get('drive_cpu_s', float('nan'))):.2f} s CPU")
    if "peer" in results:
        peer = results["peer"]
        lines.append(f"  peer  lap {_lap(peer)}, trained in {peer['cpu_s']:.1f} s CPU")
    if results.get("regret") is not None:
        lines.append(f"  regret {100 * results['regret']:.1f}%")
    if results.get("speedup") is not None:
        lines.append(f"  speed-up {results['speedup']:.1f}x (flat CPU / abstract stage CPU)")
    if results.get("speedup_end_to_end") is not None:
        lines.append(f"  speed-up end to end {results['speedup_end_to_end']:.1f}x "
                     "(flat CPU / (abstract stage CPU + lap controller CPU))")
    lines.append(f"  outputs: {out_dir}")
    return "\n".join(lines)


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
    print(summary(results, out_dir))


if __name__ == "__main__":
    main()
