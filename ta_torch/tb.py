"""TensorBoard logging: namespaced scalars, the final metrics as hparams, and figures."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from omegaconf import OmegaConf

if TYPE_CHECKING:
    from typing_extensions import Self  # typing.Self from Python 3.11


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        elif isinstance(v, (int, float, str, bool)):
            out[key] = v
    return out


class Board:
    """A ``SummaryWriter`` (or nothing, when ``log_dir`` is None) with the run's conventions.

    With ``heartbeat=True`` every ``scalar_fn`` callback is also a ``progress.Heartbeat``: a long learning loop
    prints its latest learning-curve values through ``logging`` every ``progress.every_s`` seconds.
    """

    def __init__(self, log_dir: Path | None, heartbeat: bool = False):
        self.heartbeat = heartbeat
        self.writer = None
        if log_dir is not None:
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(log_dir=str(Path(log_dir) / "tb"))

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        if self.writer is not None:
            self.writer.close()

    def scalar(self, tag: str, value: float, step: int) -> None:
        if self.writer is not None and value is not None:
            self.writer.add_scalar(tag, float(value), step)

    def scalar_fn(self, prefix: str):
        def log_scalar(tag, value, step):
            self.scalar(f"{prefix}/{tag}", value, step)

        if self.heartbeat:
            from ta_torch.progress import Heartbeat

            return Heartbeat(prefix, log_scalar)
        return log_scalar

    def figure(self, tag: str, fig) -> None:
        if self.writer is not None:
            self.writer.add_figure(tag, fig)

    def final(self, results: dict) -> None:
        """Hyper-parameters (the config, flattened) and final metrics, for the HParams tab."""
        if self.writer is None:
            return
        config = results.get("config", {})
        hparams = _flatten(OmegaConf.to_container(OmegaConf.create(config)) if config else {})
        hparams = {k: v for k, v in hparams.items() if not k.startswith(("hydra", "library"))}
        metrics = {}
        for stage in ("flat", "hrl", "peer"):
            if stage in results:
                r = results[stage]
                metrics[f"final/{stage}_finished"] = float(bool(r["finished"]))
                if r["finished"]:  # a failed lap is never a number of steps (SPEC section 6)
                    metrics[f"final/{stage}_steps"] = float(r["steps"])
                metrics[f"final/{stage}_cpu_s"] = float(r["cpu_s"])
        for key in ("regret", "speedup"):
            if results.get(key) is not None:
                metrics[f"final/{key}"] = float(results[key])
        self.writer.add_hparams(hparams, metrics, run_name=".")
