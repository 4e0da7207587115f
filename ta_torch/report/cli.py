"""Reports over a Hydra sweep: the paper's Tables 1-2, the coarseness study, transfer, the random-track benchmark,
the paper's own pipeline and the deep-RL peers, each over any number of seeds.

    python -m ta_torch.report <multirun_dir> [--kind auto|tables|coarseness|transfer|transfer_random|paper_method|
                              peers] [--baseline PATH ...]

reads every ``results.json`` under the sweep directory (one per job) and writes, into that directory,
``report_<kind>.md`` (Markdown tables, printed too), one CSV per table, ``jobs.csv`` (one row per job, every number
the tables aggregate) and the kind's figure (``learners.png``, ``coarseness.png`` or ``transfer_random.png``; the
peers report is one table, ``peers.csv``, without a figure).

The report itself is ``ta_torch.report.write.write_report``.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from ta_torch.report.jobs import KINDS
from ta_torch.report.write import write_report


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m ta_torch.report", description=__doc__.split("\n\n")[0])
    parser.add_argument("sweep_dir", type=Path, help="a Hydra multirun directory (hydra.sweep.dir)")
    parser.add_argument("--kind", default="auto", choices=("auto", *KINDS))
    parser.add_argument("--baseline", action="append", default=[], type=Path,
                        help="a results.json or a directory of them with flat results, for jobs without one")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        path = write_report(args.sweep_dir, args.kind, args.baseline)
    except (FileNotFoundError, ValueError) as err:
        parser.error(str(err))
    print(path.read_text())
    print(f"written: {path}")
