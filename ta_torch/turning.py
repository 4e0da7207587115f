"""How much a lap weaves: ``python -m ta_torch.turning <sweep or run dir> [--by KEY] [--lost-steps]``.

A lap's *turning ratio* is its total absolute heading change over the least a lap of its track needs, 90 degrees
for every turn tile: 1.0 is a lap that turns only where the track does, and every degree of weaving down a straight
adds to it. Read from the exported trajectories (``trajectories/*.json``, SPEC section 6), so it measures any
policy's laps, flat or hierarchical, of any run. The command prints, per policy (and per value of an override
``KEY`` of the job directories' names, e.g. ``controller.centre_tie``, or of several, comma-separated), the mean
turning ratio and steps of the finished laps. With ``--lost-steps`` it prints instead, for every run that exported both a flat and an HRL lap,
where the HRL lap spends its extra steps (``lost_steps``).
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


LOST_KINDS = ("turns", "straights 1-2 after a turn", "other straights")


def lost_steps(hrl: dict, flat: dict) -> dict[str, int]:
    """Steps lap ``hrl`` takes beyond lap ``flat`` of the same track, summed over the tiles of each kind of
    ``LOST_KINDS`` (a straight counts as "after a turn" for the first two tiles after one). A step is counted in the
    tile of the state it starts from (a state's fifth entry, SPEC section 6)."""
    if hrl["track"] != flat["track"]:
        raise ValueError(f"lost_steps: the laps are on different tracks ({hrl['track']!r}, {flat['track']!r})")
    def per_tile(trajectory: dict) -> list[int]:
        count = [0] * len(trajectory["track"])
        for state in trajectory["states"][:-1]:
            count[int(state[4])] += 1
        return count
    extra = [a - b for a, b in zip(per_tile(hrl), per_tile(flat))]
    out = dict.fromkeys(LOST_KINDS, 0)
    since = 3
    for tile, steps in zip(hrl["track"], extra):
        since = 0 if tile != "S" else since + 1
        out[LOST_KINDS[0] if tile != "S" else LOST_KINDS[1] if since <= 2 else LOST_KINDS[2]] += steps
    return out


def summarise(root: Path, by: str | None = None) -> dict[tuple[str, str], dict[str, float]]:
    """``{(policy, value of by): {"laps", "turning", "steps"}}`` over the finished laps under ``root``; ``by`` may name
    several keys, comma-separated, whose values are then joined by ``" / "``."""
    groups: dict[tuple[str, str], list[tuple[float, int]]] = defaultdict(list)
    for path in sorted(root.rglob("trajectories/*.json")):
        trajectory = json.loads(path.read_text())
        if not trajectory.get("finished"):
            continue
        values = []
        for key in by.split(",") if by else ():
            found = re.search(rf"(?:^|,|_){re.escape(key)}=([^,]+)", path.parent.parent.name)
            values.append(found.group(1) if found else "?")
        value = " / ".join(values)
        groups[(trajectory.get("policy", path.stem), value)].append((turning_ratio(trajectory), trajectory["steps"]))
    return {key: {"laps": len(rows), "turning": sum(r[0] for r in rows) / len(rows),
                  "steps": sum(r[1] for r in rows) / len(rows)} for key, rows in sorted(groups.items())}


def main(argv: Sequence[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(prog="python -m ta_torch.turning", description=__doc__.splitlines()[0])
    parser.add_argument("root", type=Path, help="a run or sweep directory (its trajectories/*.json are read)")
    parser.add_argument("--by", default=None,
                        help="group by this override of the job directories' names (several: comma-separated)")
    parser.add_argument("--lost-steps", action="store_true",
                        help="per run with a flat and an HRL lap: the HRL lap's extra steps by kind of tile")
    args = parser.parse_args(argv)
    if not args.root.is_dir():
        raise SystemExit(f"python -m ta_torch.turning: {args.root} is not a directory")
    if args.lost_steps:
        rows = {}
        for folder in sorted(p.parent for p in args.root.rglob("trajectories/hrl.json")):
            laps = [json.loads((folder / f"{name}.json").read_text()) for name in ("hrl", "flat")
                    if (folder / f"{name}.json").exists()]
            if len(laps) == 2 and all(lap.get("finished") for lap in laps):
                rows[str(folder.parent.relative_to(args.root))] = lost_steps(*laps)
        print("| run | " + " | ".join(LOST_KINDS) + " | total |")
        print("|---|" + "---:|" * (len(LOST_KINDS) + 1))
        for run, row in rows.items():
            print(f"| {run} | " + " | ".join(str(row[k]) for k in LOST_KINDS) + f" | {sum(row.values())} |")
        return rows
    out = summarise(args.root, args.by)
    print(f"| policy | {args.by or ''} | finished laps | turning ratio (mean) | steps (mean) |")
    print("|---|---|---:|---:|---:|")
    for (policy, value), row in out.items():
        print(f"| {policy} | {value} | {row['laps']} | {row['turning']:.3f} | {row['steps']:.1f} |")
    return out


if __name__ == "__main__":
    main()
