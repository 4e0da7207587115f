"""The stored files' inventory: list them, and prune those that can never be used again.

``python -m ta_torch.inventory list [DIR] [--checkpoints DIR]`` judges every stored file (option libraries, option
models, checkpoints; ``ta_torch.store``) and option-model directory: ``current``; ``stale``, which can never be used
again (written for another format version or other dynamics, or a model of a library that is gone, stale or
re-learned); ``unusable`` (refused, but kept: delete it by hand); or ``temporary`` (a leftover of an interrupted
write once it is ``TMP_STALE_S`` old). ``python -m ta_torch.inventory prune [DIR] [--checkpoints DIR] [--dry-run]``
removes the stale entries and the old temporary files (``--dry-run``: says what would go, removes nothing).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import NamedTuple

from ta_torch.checkpoint import STORE_KIND as CHECKPOINT_KIND
from ta_torch.io import TMP_SUFFIX
from ta_torch.library import STORE_KIND as LIBRARY_KIND
from ta_torch.library import library_fingerprint
from ta_torch.option_model import STORE_KIND as MODEL_KIND
from ta_torch.store import Header, Kind, StoreError, parse_header, problem

TMP_STALE_S = 3600.0  # a temporary file untouched this long is a leftover of an interrupted write


class Entry(NamedTuple):
    """One stored thing found by ``scan``: a file or an option-model directory.

    ``state`` is ``current``, ``stale`` (can never be used again: ``prunable``), ``unusable`` (refused, but not
    removed by prune: delete it by hand) or ``temporary``."""

    path: Path
    what: str
    size: int
    state: str
    detail: str
    prunable: bool


def _kinds() -> dict[str, Kind]:
    return {k.name: k for k in (LIBRARY_KIND, MODEL_KIND, CHECKPOINT_KIND)}


def _kind_of(meta: dict, kinds: dict[str, Kind]) -> Kind | None:
    if "ta_torch_kind" in meta:
        return kinds.get(meta["ta_torch_kind"])
    return next((k for k in kinds.values() if k.legacy_keys and all(key in meta for key in k.legacy_keys)), None)


def _is_tmp(path: Path) -> bool:
    return path.name.startswith(".") and path.name.endswith(TMP_SUFFIX) and path.is_file()


def _tmp_entry(path: Path, now: float) -> Entry:
    age = now - path.stat().st_mtime
    old = age >= TMP_STALE_S
    detail = (f"leftover of an interrupted write, {age / 3600:.1f} h old" if old
              else f"modified {age:.0f} s ago: a write may be in progress, kept")
    return Entry(path, "temporary file", path.stat().st_size, "temporary", detail, old)


def _file_entry(path: Path, kinds: dict[str, Kind], fallback: Kind) -> tuple[Entry, Header | None]:
    size = path.stat().st_size
    try:
        header = parse_header(path, fallback)
    except StoreError as err:
        return Entry(path, fallback.label, size, "unusable", str(err), False), None
    kind = _kind_of(header.metadata, kinds)
    if kind is None:
        return Entry(path, "file", size, "unusable", "not a ta_torch file (no ta_torch_kind); kept", False), None
    meta = header.metadata
    detail = {"library": lambda: _library_detail(meta), "option_model": lambda: meta.get("context", "?"),
              "checkpoint": lambda: f"key {meta.get('key', '?')}"}[kind.name]()
    found = problem(header, kind)
    if found is None:
        return Entry(path, kind.label, size, "current", detail, False), header
    return Entry(path, kind.label, size, "stale" if found.stale else "unusable", f"{detail}: {found.text}",
                 found.stale), header


def _library_detail(meta: dict) -> str:
    try:
        part, learner = json.loads(meta["partition"]), json.loads(meta["learner"])
        return f"{part['n_u']}x{part['n_h']}x{part['n_v']} {learner.get('name', '?')}"
    except (KeyError, TypeError, AttributeError, json.JSONDecodeError):
        return "?"


def _model_entry(directory: Path, kinds: dict[str, Kind], now: float) -> tuple[Entry, list[Entry]]:
    """An option-model directory ``<library stem>.model-<hash>/`` and the temporary files inside it."""
    files = sorted(p for p in directory.iterdir() if p.suffix == ".safetensors" and p.is_file())
    tmps = [_tmp_entry(p, now) for p in sorted(directory.iterdir()) if _is_tmp(p)]
    size = sum(p.stat().st_size for p in files)
    label = kinds["option_model"].label
    contexts = ", ".join(p.stem for p in files) or "no tables"
    library = directory.with_name(directory.name.split(".model-")[0] + ".safetensors")

    def entry(state: str, why: str, prunable: bool) -> tuple[Entry, list[Entry]]:
        return Entry(directory, label, size, state, f"{contexts}: {why}" if why else contexts, prunable), tmps

    if not library.is_file():
        return entry("stale", f"its library {library.name} is gone", True)
    lib_entry, lib_header = _file_entry(library, kinds, kinds["library"])
    if lib_entry.state == "stale":
        return entry("stale", f"its library {library.name} is stale", True)
    if lib_entry.state != "current" or lib_header is None:
        return entry("unusable", f"its library {library.name} is unusable (prune removes this once it is deleted)",
                     False)
    fingerprint = library_fingerprint(lib_header)
    usable, unreadable, stale = 0, 0, ""
    for path in files:
        model, header = _file_entry(path, kinds, kinds["option_model"])
        if model.state == "current" and header.metadata.get("library") != fingerprint:
            stale = stale or f"built from an earlier library than {library.name} as it is now"
        elif model.state == "current":
            usable += 1
        elif model.state == "stale":
            stale = stale or f"{path.name} {model.detail.split(': ', 1)[-1]}"
        else:
            unreadable += 1
    if usable or not files:
        return entry("current", f"built from {library.name} as it is now" if usable else "", False)
    if unreadable:
        return entry("unusable", "holds unreadable tables; delete it by hand", False)
    return entry("stale", stale, True)


def scan(libraries: Path, checkpoints: Path | None = None, now: float | None = None) -> list[Entry]:
    """Every stored file and option-model directory in ``libraries`` and ``checkpoints``, judged."""
    kinds, now = _kinds(), time.time() if now is None else now
    entries = []
    for directory, fallback in ((Path(libraries), kinds["library"]), (checkpoints, kinds["checkpoint"])):
        if directory is None or not Path(directory).is_dir():
            continue
        for path in sorted(Path(directory).iterdir()):
            if _is_tmp(path):
                entries.append(_tmp_entry(path, now))
            elif path.is_dir() and ".model-" in path.name:
                model, tmps = _model_entry(path, kinds, now)
                entries += [model, *tmps]
            elif path.is_file() and path.suffix == ".safetensors":
                entries.append(_file_entry(path, kinds, fallback)[0])
    return entries


def _mib(size: int) -> str:
    return f"{size / 2**20:.2f} MiB"


def _remove(entry: Entry) -> None:
    if not entry.path.is_dir():
        entry.path.unlink(missing_ok=True)
        return
    for path in entry.path.iterdir():
        if path.suffix == ".safetensors" or _is_tmp(path):
            path.unlink(missing_ok=True)
    try:
        entry.path.rmdir()
    except OSError:  # it holds files the store did not write: they stay
        pass


def _name(entry: Entry) -> str:
    return f"{entry.path}/" if entry.path.is_dir() else str(entry.path)


def list_command(entries: list[Entry], out=sys.stdout) -> None:
    for e in entries:
        print(f"{e.state:9} {_name(e)}  {_mib(e.size)}  {e.what}: {e.detail}", file=out)
    stale = sum(e.size for e in entries if e.prunable)
    print(f"{len(entries)} entries, {_mib(sum(e.size for e in entries))}; {_mib(stale)} can be pruned "
          "(python -m ta_torch.inventory prune)", file=out)


def prune_command(entries: list[Entry], dry_run: bool, out=sys.stdout) -> int:
    """Remove the prunable entries (or say what would go); returns the bytes freed."""
    freed = 0
    for e in entries:
        if e.prunable:
            print(f"{'would remove' if dry_run else 'removed'} {_name(e)} ({e.detail}), {_mib(e.size)}", file=out)
            if not dry_run:
                _remove(e)
            freed += e.size
    print(f"{'would free' if dry_run else 'freed'} {_mib(freed)}", file=out)
    return freed


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ta_torch.inventory", description=__doc__.split("\n")[0])
    parser.add_argument("command", choices=["list", "prune"])
    parser.add_argument("dir", nargs="?", default="outputs/libraries", help="option libraries and their models")
    parser.add_argument("--checkpoints", default="outputs/checkpoints", help="checkpoints (default %(default)s)")
    parser.add_argument("--dry-run", action="store_true", help="prune: say what would be removed, remove nothing")
    args = parser.parse_args(argv)
    entries = scan(Path(args.dir), Path(args.checkpoints))
    if args.command == "list":
        list_command(entries)
    else:
        prune_command(entries, args.dry_run)
    return 0


if __name__ == "__main__":
    sys.exit(main())
