"""TensorBoard logging: namespaced scalars, the final metrics as an HParams session, and figures.

The HParams entry of a run holds what tells it apart from the other runs of its sweep: the overrides its command
line and its sweep set (``job_hparams``), with their sweep's values as discrete domains, the varying ones marked so
that TensorBoard shows them first. Every run declares the same metrics (``METRICS``) and writes only those it has,
so a sweep of different methods fills one table and a missing value is an empty cell, never a made-up number.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING

from omegaconf import DictConfig, ListConfig, OmegaConf

from ta_torch.track import STANDARD_TRACKS

if TYPE_CHECKING:
    from typing_extensions import Self  # typing.Self from Python 3.11

STAGES = ("flat", "hrl", "peer")
# the metrics of every run's HParams entry, in table order; a run writes those it has (``final_metrics``)
# (TensorBoard ticks the first five: the laps and CPU times of the flat baseline and the HRL stage, and the regret)
METRICS = ("final/flat_steps", "final/hrl_steps", "final/flat_cpu_s", "final/hrl_cpu_s", "final/regret",
           "final/speedup", "final/speedup_end_to_end", "final/peer_steps", "final/peer_cpu_s", *(f"final/{s}_finished" for s in STAGES))
HPARAMS_RUN = "hparams"  # the subdirectory of tb/ that holds the HParams session and its metric values
# overrides that say where files go or what is printed, never what is computed: not hyper-parameters
NOT_HPARAMS = ("library.dir", "checkpoint", "progress", "tensorboard", "figures")

HParam = str | float | int | bool


def final_metrics(results: dict) -> dict[str, float]:
    """The ``METRICS`` that ``results`` (a run's results.json) has values for: a stage that did not run has none,
    and a lap that did not finish has no number of steps (SPEC section 6)."""
    metrics = {}
    for stage in STAGES:
        if stage in results:
            r = results[stage]
            metrics[f"final/{stage}_finished"] = float(bool(r["finished"]))
            if r["finished"]:
                metrics[f"final/{stage}_steps"] = float(r["steps"])
            metrics[f"final/{stage}_cpu_s"] = float(r["cpu_s"])
    for key in ("regret", "speedup", "speedup_end_to_end"):
        if results.get(key) is not None:
            metrics[f"final/{key}"] = float(results[key])
    return metrics


def hparams_summaries(hparams: dict[str, HParam], domains: dict[str, list | None] | None = None,
                      metrics: Iterable[str] = METRICS) -> list:
    """The three HParams summaries of a session: the experiment (every hparam, those of ``domains`` with their
    values as a discrete domain and marked ``differs`` where it has more than one, and the declared ``metrics``),
    the session's values and its end.

    ``domains[name]`` lists the values ``name`` takes in the sweep (None: it varies over an interval). A name without one gets no domain, since
    TensorBoard's filter would hide every run whose value is not in it (another run, another sweep); it never
    differs. A number is a float to TensorBoard, a bool a bool, anything else its string.
    """
    from tensorboard.compat.proto.summary_pb2 import Summary
    from tensorboard.plugins.hparams import api_pb2, metadata, plugin_data_pb2

    domains = domains or {}
    now = time.time()
    start = plugin_data_pb2.SessionStartInfo(start_time_secs=now)
    infos = []
    for name, value in hparams.items():
        value = _coerce(value, value)
        kind, field = {bool: (api_pb2.DATA_TYPE_BOOL, "bool_value"), float: (api_pb2.DATA_TYPE_FLOAT64, "number_value"),
                       str: (api_pb2.DATA_TYPE_STRING, "string_value")}[type(value)]
        setattr(start.hparams[name], field, value)
        info = api_pb2.HParamInfo(name=name, type=kind)
        if name in domains and domains[name] is None:  # swept over an interval: varies, values unknown
            info.differs = True
        elif name in domains:
            domain = list(dict.fromkeys([*(_coerce(d, value) for d in domains[name]), value]))
            info.differs = len(domain) > 1
            info.domain_discrete.extend(domain)
        infos.append(info)
    experiment = api_pb2.Experiment(hparam_infos=infos, time_created_secs=now,
                                    metric_infos=[api_pb2.MetricInfo(name=api_pb2.MetricName(tag=m)) for m in metrics])
    end = plugin_data_pb2.SessionEndInfo(status=api_pb2.STATUS_SUCCESS, end_time_secs=now)
    parts = ((metadata.EXPERIMENT_TAG, plugin_data_pb2.HParamsPluginData(experiment=experiment)),
             (metadata.SESSION_START_INFO_TAG, plugin_data_pb2.HParamsPluginData(session_start_info=start)),
             (metadata.SESSION_END_INFO_TAG, plugin_data_pb2.HParamsPluginData(session_end_info=end)))
    return [Summary(value=[Summary.Value(tag=tag, metadata=metadata.create_summary_metadata(data),
                                         tensor=metadata.NULL_TENSOR)]) for tag, data in parts]


def _coerce(value, like) -> HParam:
    """``value`` as the TensorBoard type of ``like``: bool, float (any number) or str (anything else)."""
    if isinstance(like, bool):
        return value if isinstance(value, bool) else str(value).lower() == "true"
    if isinstance(like, (int, float)):
        return float(value)
    return "null" if value is None else str(value)


# -- what a run logs as hparams ---------------------------------------------------------------------------------


def method_label(cfg: DictConfig) -> str:
    """The method a config runs, named as ``conf/method`` names them (``flat``, ``flat_qlearning``, ``dp``,
    ``dp_simulated``, ``qlearning``, ``dqn``, ``ppo``), joined by ``+`` where it runs several stages (the default
    config: ``flat+dp``)."""
    def target(group: str) -> str:
        return str(OmegaConf.select(cfg, f"{group}._target_", default="")).rsplit(".", 1)[-1]

    parts = []
    if OmegaConf.select(cfg, "stages.flat", default=False):
        parts.append("flat" if target("low_level") == "ValueIteration" else "flat_qlearning")
    if OmegaConf.select(cfg, "stages.hrl", default=False):
        if target("abstract") == "AbstractQLearning":
            parts.append("qlearning")
        else:
            precompute = OmegaConf.select(cfg, "abstract.precompute", default=True)
            parts.append("dp" if precompute in (True, None) else "dp_simulated")
    if OmegaConf.select(cfg, "stages.peer", default=False):
        parts.append(str(OmegaConf.select(cfg, "peer.algo", default="peer")))
    return "+".join(parts) or "none"


def track_label(cfg: DictConfig) -> str:
    """The track's name where it is a standard track (``m1``), else its tile string."""
    name, tiles = OmegaConf.select(cfg, "track.name"), OmegaConf.select(cfg, "track.tiles")
    return str(name) if name in STANDARD_TRACKS and STANDARD_TRACKS[name] == tiles else str(tiles)


def core_hparams(cfg: DictConfig, method: str | None = None) -> dict[str, HParam]:
    """``method``, ``seed`` and ``track`` of a run: the hparams of a run outside Hydra (the Python API)."""
    return {"method": method or method_label(cfg), "seed": cfg.seed, "track": track_label(cfg)}


def override_hparams(cfg: DictConfig, task: Iterable[str], sweep: Iterable[str] = (),
                     choices: dict | None = None) -> tuple[dict[str, HParam], dict[str, list | None]]:
    """The hparams of a Hydra job and their domains.

    Args:
        cfg: the job's config.
        task: the job's own overrides (``hydra.overrides.task``), e.g. ``["+method=dp", "seed=1"]``.
        sweep: the sweep's overrides, sweeps included (``seed=0,1``): its ``hydra.sweeper.params``, then its
            command line (a later one of a key wins, as in Hydra's sweeper); they give the domains.
        choices: the config groups chosen (``hydra.runtime.choices``).

    Returns:
        ``(hparams, domains)``: every override of ``task`` (its value in ``cfg``, or the group chosen), less those
        that are no hyper-parameter (``NOT_HPARAMS``), and ``method``, ``seed`` and ``track`` where ``task`` does not
        set them; ``domains[key]``: the values of each key the sweep sweeps.
    """
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.core.override_parser.types import Transformer

    choices = dict(choices or {})
    parser = OverridesParser.create()
    hparams: dict[str, HParam] = {}
    for o in parser.parse_overrides(list(task)):
        key = o.key_or_group
        if o.is_delete() or key.startswith(NOT_HPARAMS) or key.startswith("hydra"):
            continue
        value = OmegaConf.select(cfg, key, default=None) if key not in choices else choices[key]
        if value is None or isinstance(value, (DictConfig, ListConfig)):
            value = choices.get(key, o.get_value_element_as_str())
        hparams[key] = value
    method = choices.get("method")
    core = core_hparams(cfg, method if isinstance(method, str) else None)
    if not any(k == "track" or k.startswith("track.") for k in hparams):
        hparams["track"] = core["track"]
    for key in ("method", "seed"):
        hparams.setdefault(key, core[key])
    domains: dict[str, list | None] = {}
    for o in parser.parse_overrides(list(sweep)):
        if o.key_or_group in hparams and o.is_sweep_override():
            try:
                domains[o.key_or_group] = list(o.sweep_iterator(transformer=Transformer.identity))
            except Exception:  # noqa: BLE001 - an interval sweep (optuna): varies, no discrete domain
                domains[o.key_or_group] = None
    return hparams, domains


def sweep_overrides(params, task) -> list[str]:
    """A sweep's override lines: its ``hydra.sweeper.params`` as ``key=values``, then its command line's overrides
    (``hydra.overrides.task``; a later line of a key wins, as in Hydra's basic sweeper)."""
    return [*(f"{k}={v}" for k, v in (params or {}).items()), *(task or [])]


def job_hparams(cfg: DictConfig, out_dir: Path) -> tuple[dict[str, HParam], dict[str, list | None]]:
    """The hparams of a run and their domains: ``override_hparams`` of the Hydra job writing into ``out_dir``,
    whose sweep is read from the ``multirun.yaml`` Hydra writes into the sweep's directory; outside Hydra (the Python
    API), ``core_hparams``."""
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    hc = HydraConfig.get() if HydraConfig.initialized() else None
    if hc is None or Path(hc.runtime.output_dir).resolve() != Path(out_dir).resolve():
        return core_hparams(cfg), {}
    sweep = sweep_overrides(hc.sweeper.get("params"), hc.overrides.task)
    multirun = hc.mode == RunMode.MULTIRUN
    for folder in Path(out_dir).resolve().parents if multirun else ():  # a job's folder may be nested (a '/')
        if (folder / "multirun.yaml").is_file():
            saved = OmegaConf.load(folder / "multirun.yaml").hydra
            params = OmegaConf.select(saved, "sweeper.params", default=None) or {}
            sweep = sweep_overrides(params, saved.overrides.task)
            break
    return override_hparams(cfg, hc.overrides.task, sweep, OmegaConf.to_container(hc.runtime.choices))


class Board:
    """A ``SummaryWriter`` (or nothing, when ``log_dir`` is None) with the run's conventions.

    With ``heartbeat=True`` every ``scalar_fn`` callback is also a ``progress.Heartbeat``: a long learning loop
    prints its latest learning-curve values through ``logging`` every ``progress.every_s`` seconds.
    """

    def __init__(self, log_dir: Path | None, heartbeat: bool = False):
        self.heartbeat = heartbeat
        self.writer = None
        self.pending: list[tuple[str, float, int]] = []  # the points of ``scalar_fn(..., defer=True)`` callbacks
        if log_dir is not None:
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(log_dir=str(Path(log_dir) / "tb"))

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        if self.writer is not None:
            self.flush()
            self.writer.close()

    def scalar(self, tag: str, value: float, step: int) -> None:
        if self.writer is not None and value is not None:
            self.writer.add_scalar(tag, float(value), step)

    def flush(self) -> None:
        """Write the points the deferred callbacks kept."""
        for point in self.pending:
            self.scalar(*point)
        self.pending.clear()

    def scalar_fn(self, prefix: str, defer: bool = False):
        """A ``log(tag, value, step)`` callback writing ``<prefix>/<tag>``; with ``defer=True`` it keeps the points
        in memory, and ``flush`` (or the end of the run) writes them: for a timed stage that logs often, whose CPU
        time would otherwise count the writing (some 0.5 ms a point, the writer's thread included)."""
        def log_scalar(tag, value, step):
            if defer:
                if self.writer is not None and value is not None:
                    self.pending.append((f"{prefix}/{tag}", float(value), step))
            else:
                self.scalar(f"{prefix}/{tag}", value, step)

        if self.heartbeat:
            from ta_torch.progress import Heartbeat

            return Heartbeat(prefix, log_scalar)
        return log_scalar

    def figure(self, tag: str, fig) -> None:
        if self.writer is not None:
            self.writer.add_figure(tag, fig)

    def final(self, results: dict, hparams: dict[str, HParam], domains: dict[str, list | None] | None = None) -> None:
        """The run's HParams session, in the run ``tb/hparams``: ``hparams`` with their ``domains``
        (``hparams_summaries``), every ``METRICS`` name declared, and the values ``results`` has
        (``final_metrics``), each one scalar at step 0."""
        if self.writer is None:
            return
        from torch.utils.tensorboard import SummaryWriter

        with SummaryWriter(log_dir=str(Path(self.writer.log_dir) / HPARAMS_RUN)) as session:
            for summary in hparams_summaries(hparams, domains):
                session.file_writer.add_summary(summary)
            for tag, value in final_metrics(results).items():
                session.add_scalar(tag, value, 0)
