"""The command line of the reports, ``python -m ta_torch.report <multirun_dir> [--kind ...] [--baseline PATH ...]``
(the package's docstring says what each kind writes).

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
