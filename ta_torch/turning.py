"""How much a lap weaves: ``python -m ta_torch.turning <sweep or run dir> [--by KEY]``.

A lap's *turning ratio* is its total absolute heading change over the least a lap of its track needs, 90 degrees
for every turn tile: 1.0 is a lap that turns only where the track does, and every degree of weaving down a straight
adds to it. Read from the exported trajectories (``trajectories/*.json``, SPEC section 6), so it measures any
policy's laps, flat or hierarchical, of any run. The command prints, per policy (and per value of an override
``KEY`` of the job directories' names, e.g. ``controller.centre_tie``), the mean turning ratio and steps of the
finished laps.
"""

from __future__ import annotations

import argparse
import json
import math
import re
from collections import defaultdict
from collections.abc import Sequence
from itertools import pairwise
from pathlib import Path


def turning_ratio(trajectory: dict) -> float:
    """Total absolute heading change of ``trajectory`` (its ``states``' headings, radians, wrapped to the shorter
    way) over 90 degrees per turn tile of its ``track``; a track without turns divides by one turn's 90 degrees."""
    headings = [state[2] for state in trajectory["states"]]
    total = sum(abs(math.remainder(b - a, 2 * math.pi)) for a, b in pairwise(headings))
    turns = sum(tile != "S" for tile in trajectory["track"])
    return total / (math.pi / 2 * max(turns, 1))


def summarise(root: Path, by: str | None = None) -> dict[tuple[str, str], dict[str, float]]:
    """``{(policy, value of by): {"laps", "turning", "steps"}}`` over the finished laps under ``root``."""
    groups: dict[tuple[str, str], list[tuple[float, int]]] = defaultdict(list)
    for path in sorted(root.rglob("trajectories/*.json")):
        trajectory = json.loads(path.read_text())
        if not trajectory.get("finished"):
            continue
        value = ""
        if by:
            found = re.search(rf"(?:^|,|_){re.escape(by)}=([^,]+)", path.parent.parent.name)
            value = found.group(1) if found else "?"
        groups[(trajectory.get("policy", path.stem), value)].append((turning_ratio(trajectory), trajectory["steps"]))
    return {key: {"laps": len(rows), "turning": sum(r[0] for r in rows) / len(rows),
                  "steps": sum(r[1] for r in rows) / len(rows)} for key, rows in sorted(groups.items())}


def main(argv: Sequence[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(prog="python -m ta_torch.turning", description=__doc__.splitlines()[0])
    parser.add_argument("root", type=Path, help="a run or sweep directory (its trajectories/*.json are read)")
    parser.add_argument("--by", default=None, help="group by this override of the job directories' names")
    args = parser.parse_args(argv)
    if not args.root.is_dir():
        raise SystemExit(f"python -m ta_torch.turning: {args.root} is not a directory")
    out = summarise(args.root, args.by)
    print(f"| policy | {args.by or ''} | finished laps | turning ratio (mean) | steps (mean) |")
    print("|---|---|---:|---:|---:|")
    for (policy, value), row in out.items():
        print(f"| {policy} | {value} | {row['laps']} | {row['turning']:.3f} | {row['steps']:.1f} |")
    return out


if __name__ == "__main__":
    main()
