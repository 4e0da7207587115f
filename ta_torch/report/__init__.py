"""Reports over a Hydra sweep: the paper's Tables 1-2, the coarseness study, transfer, the random-track benchmark,
the paper's own pipeline and the deep-RL peers, each over any number of seeds.

    python -m ta_torch.report <multirun_dir> [--kind auto|tables|coarseness|transfer|transfer_random|paper_method|
                              peers|scaling] [--baseline PATH ...]

reads every ``results.json`` under the sweep directory (one per job) and writes, into that directory,
``report_<kind>.md`` (Markdown tables, printed too), one CSV per table, ``jobs.csv`` (one row per job, every number
the tables aggregate) and the kind's figure (``learners.png``, ``coarseness.png``, ``transfer_random.png`` or
``scaling.png``; the peers report is one table, ``peers.csv``, without a figure).

Jobs are grouped by what they ran: the track, the partition and the *method* (``conf/method``): the flat baseline
(``flat``; ``method=flat`` and ``method=flat_qlearning`` are told apart by their flat learner), the HRL stage with its
abstract learner, told apart by what the job recorded (``hrl.abstract``): ``dp`` (the DP on the stored option model),
``dp_simulated`` (the DP with ``precompute=false``) or ``qlearning`` (Algorithm 1), or a deep agent of the peer stage
(``dqn``, ``ppo``: ``peer.agent``).
The jobs of a group are its seeds: a cell over one job is that job's number; over several it reads
``mean ± sd (min-max)`` (sd: the sample standard deviation), and a ``finished`` column counts the laps that finished.
A lap that did not finish reads ``not finished``, never a number, and takes no part in a mean; a stage switched off
reads ``off``.

A job without a flat stage borrows the flat result of the job of the same track, seed, grid and flat learner (the
experiments run the flat baseline once per track and seed, in a job of its own), from the sweep, else from
``--baseline`` (a results.json, or a directory searched for them, e.g. the paper-tables sweep). A flat learner without
a seed (value iteration) may lend its result to every seed. Speed-up is the flat stage's CPU s over the abstract
stage's (SPEC section 6); every table that shows one abstract learner's speed-up shows every learner's the sweep ran,
each labelled, and names those it did not run. Beside it, the speed-up end to end divides the flat stage's CPU s by
the abstract stage's and the lap controller's together (``hrl.controller_cpu_s``: its choices with their look-ahead); a
results.json that did not record it gets it from its stages and the flat result it uses.

A sweep writes its report when it ends through the Hydra callback ``callbacks.SweepReport``.

The package: ``jobs`` (finding and loading a sweep's jobs, the borrowed baselines, one ``Row`` per job), ``stats``
(statistics over seeds, grouping), ``tables`` (cells, Markdown and CSV tables, ``jobs.csv``), ``kinds`` (the report
kinds of the HRL stage), ``peers`` (the peers report), ``scaling`` (the scaling report and its log-log fits),
``write`` (``write_report`` and the figures) and ``cli``.
"""

from ta_torch.report.cli import main
from ta_torch.report.jobs import (
           KINDS,
           METHODS,
           Baselines,
           Job,
           Row,
           detect_kind,
           jobs_without_results,
           load_jobs,
           make_rows,
)
from ta_torch.report.stats import Stat, percentile, stat
from ta_torch.report.tables import Cell, Table
from ta_torch.report.write import write_report

__all__ = ["KINDS", "METHODS", "Baselines", "Cell", "Job", "Row", "Stat", "Table", "detect_kind",
           "jobs_without_results", "load_jobs", "main", "make_rows", "percentile", "stat", "write_report"]
