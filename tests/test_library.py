"""Option library files (``ta_torch.library``) and atomic writes (``ta_torch.io``).

A library is built by hand (random float32 successor values and true costs of the right shapes on a coarse grid, no
learning), saved and loaded back, bit for bit. Every file a run must not use is refused with a ``LibraryError``
whose message says why: truncated, corrupted, not a library, written for another format, partition, grid,
dynamics, pseudo-reward or learner, tensors of the wrong shape or not finite, node lists that are not the grid's,
and pickles, which are never unpickled. Loading reads a value table only when it is first used. Interrupted writes
leave the previous file intact and no temporary file behind.
"""

from __future__ import annotations

import json
import os
import pickle
import re
from pathlib import Path

import pytest
import safetensors.torch
import torch
from libraries import random_sets
from safetensors import safe_open

import ta_torch.codec
import ta_torch.io
import ta_torch.library
import ta_torch.store
from ta_torch.domain import GridSpacing, live_nodes
from ta_torch.io import atomic_write, atomic_write_text
from ta_torch.library import KEYS, LibraryError, library_name, load_library, read_metadata, save_library
from ta_torch.options import OptionLibrary
from ta_torch.partition import Partition, PseudoReward
from ta_torch.sim import DYNAMICS_VERSION

SPACING = GridSpacing(dx=0.25, dy=0.25)
PARTITION = Partition(2, 1, 1)
PSEUDO = PseudoReward()
LEARNER = {"name": "value_iteration", "max_sweeps": 3, "tol": 0.001, "chunk_nodes": 16384}


def make_library(partition: Partition = PARTITION, spacing: GridSpacing = SPACING, seed: int = 0) -> OptionLibrary:
    """A library of random option values: successor values and true costs ``(R, G)`` at the live nodes of the
    straight and the turn."""
    sets = random_sets(spacing, partition, torch.Generator().manual_seed(seed), scale=50.0)
    return OptionLibrary(spacing, partition, PSEUDO, dict(LEARNER), sets, {"cpu_s": 1.5, "S": {"sweeps": 3}})


def load(path, spacing=SPACING, partition=PARTITION, pseudo=PSEUDO, learner=LEARNER, lazy=False) -> OptionLibrary:
    """Load a library; by default every table is read and checked at once (runs read each when first used)."""
    return load_library(path, spacing, partition, pseudo, learner, lazy=lazy)


def rows(kind: str, spacing: GridSpacing = SPACING) -> int:
    return len(live_nodes(spacing.tile_grid(kind == "L"), kind == "L"))


def table(lib: OptionLibrary, name: str) -> torch.Tensor:
    """The values of tensor ``name`` (``S.succ``, ``L.v_true``) of a library."""
    kind, field = name.split(".")
    return lib.sets[kind].tables()[field].values


@pytest.fixture
def saved(tmp_path) -> tuple[OptionLibrary, Path]:
    lib = make_library()
    path = tmp_path / library_name(ta_torch.library.defining_metadata(SPACING, PARTITION, PSEUDO, LEARNER))
    save_library(lib, path)
    return lib, path


def rewrite(path: Path, tensors: dict | None = None, **metadata) -> None:
    """Re-save a library file with some tensors and metadata entries replaced (``None`` deletes an entry).

    A replaced tensor is compressed the way the store writes it. The checksums are those of the new tensors (a file
    a faulty writer made, not one damaged on disk: that is ``tests/test_store.py``'s byte flip), unless
    ``checksums`` is given."""
    with safe_open(str(path), "pt") as f:
        meta = dict(f.metadata())
        old = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118 (a safe_open handle is not a dict)
    encodings = json.loads(meta.get("encodings", "{}"))
    for key, value in metadata.items():
        if value is None:
            meta.pop(key)
        else:
            meta[key] = value
    for key, value in (tensors or {}).items():
        encodings.pop(key, None)
        if value is None:
            old.pop(key)
        else:
            blob, enc = ta_torch.codec.encode({key: value})[key]
            old[key], encodings[key] = blob, enc.to_json()
    if "encodings" in meta:
        meta["encodings"] = json.dumps(encodings, sort_keys=True)
    if "checksums" not in metadata:
        meta["checksums"] = json.dumps(ta_torch.store.checksums(old), sort_keys=True)
    safetensors.torch.save_file(old, str(path), metadata=meta)


def leftovers(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.iterdir() if p.name.endswith(ta_torch.io.TMP_SUFFIX))


# --- round trip -------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("partition", [Partition(1, 1, 1), Partition(2, 1, 1)], ids=str)
def test_round_trip(tmp_path, partition):
    lib = make_library(partition)
    path = tmp_path / "lib.safetensors"
    save_library(lib, path)
    back = load(path, partition=partition)
    assert (back.spacing, back.partition, back.pseudo, back.learner) == (SPACING, partition, PSEUDO, LEARNER)
    assert back.stats == lib.stats
    for kind in ("S", "L"):
        a, b = lib.sets[kind], back.sets[kind]
        for name in ("succ", "v_true"):
            got, want = b.tables()[name], a.tables()[name]
            assert got.shape == (rows(kind), partition.n_cells) and got.values.dtype == torch.float32
            assert torch.equal(got.values, want.values) and torch.equal(got.nodes, want.nodes)  # lossless
        assert b.grid == a.grid and b.kind == kind and type(b.policy) is type(a.policy)
    assert back.fingerprint == lib.fingerprint  # saving sets it from the file written
    assert leftovers(tmp_path) == []


def test_loading_reads_a_table_only_when_it_is_used(saved, monkeypatch):
    """A lazily loaded library reads nothing but its node lists until a table is used, then that table alone."""
    lib, path = saved
    reads = []
    real = ta_torch.store.Reader.tensor

    def spy(self, name, *args, **kwargs):
        reads.append(name)
        return real(self, name, *args, **kwargs)

    monkeypatch.setattr(ta_torch.store.Reader, "tensor", spy)
    back = load(path, lazy=True)
    assert sorted(reads) == ["L.nodes", "S.nodes"]
    local = torch.tensor([[0.3, 0.1, 0.0, 0.2]], dtype=torch.float64)
    assert torch.equal(back.sets["S"].true_costs_all_goals(local), lib.sets["S"].true_costs_all_goals(local))
    assert sorted(reads) == ["L.nodes", "S.nodes", "S.v_true"]
    back.sets["S"].greedy_actions(local, torch.zeros(1, dtype=torch.long))
    assert sorted(reads) == ["L.nodes", "S.nodes", "S.succ", "S.v_true"]  # nothing of the turn's, each once
    back.sets["S"].greedy_actions(local, torch.ones(1, dtype=torch.long))
    assert len(reads) == 4


def test_a_damaged_table_is_refused_when_it_is_first_used(saved):
    _, path = saved
    bad = table(make_library(), "L.succ").clone()
    bad[3, 0] = float("nan")
    rewrite(path, tensors={"L.succ": bad})
    back = load(path, lazy=True)  # the header and node lists are fine
    with pytest.raises(LibraryError, match=r"tensor L\.succ holds NaN or infinite values"):
        back.sets["L"].greedy_actions(torch.tensor([[0.3, 0.1, 0.0, 0.2]], dtype=torch.float64),
                                      torch.zeros(1, dtype=torch.long))


def test_library_name_is_defined_by_the_metadata():
    meta = ta_torch.library.defining_metadata(SPACING, PARTITION, PSEUDO, LEARNER)
    assert library_name(meta) == library_name(dict(meta))
    assert library_name(meta).startswith("options-2x1x1-") and library_name(meta).endswith(".safetensors")
    other = ta_torch.library.defining_metadata(SPACING, PARTITION, PseudoReward(base=1.0), LEARNER)
    assert library_name(other) != library_name(meta)


# --- truncated and corrupted files ------------------------------------------------------------------------------


@pytest.mark.parametrize("cut", ["0", "4", "8", "100", "header", "half", "all but one"])
def test_truncated_file_is_refused(saved, cut):
    _, path = saved
    data = path.read_bytes()
    header = 8 + int.from_bytes(data[:8], "little")
    length = {"header": header, "half": len(data) // 2, "all but one": len(data) - 1}.get(cut) or int(cut)
    path.write_bytes(data[:length])
    with pytest.raises(LibraryError, match=r"option library .* is truncated"):
        load(path)


@pytest.mark.parametrize(
    ("where", "junk", "match"),
    [
        ("length", b"\xff" * 8, r"truncated or not a safetensors file \(header length \d+\)"),
        ("length", (0).to_bytes(8, "little"), r"truncated or not a safetensors file \(header length 0\)"),
        ("header", b"\xff\xfe\xfd", r"corrupted: its header is not valid JSON"),
        ("header", b"}}}", r"corrupted: its header is not valid JSON"),
        ("header end", b"\x00\x00", r"corrupted: its header is not valid JSON"),
    ],
)
def test_corrupted_header_is_refused(saved, where, junk, match):
    _, path = saved
    data = bytearray(path.read_bytes())
    at = {"length": 0, "header": 8, "header end": 8 + int.from_bytes(data[:8], "little") - 2}[where]
    data[at:at + len(junk)] = junk
    path.write_bytes(bytes(data))
    with pytest.raises(LibraryError, match=match):
        load(path)


def test_corrupted_tensor_offsets_are_refused(saved):
    _, path = saved
    data = path.read_bytes()
    n = int.from_bytes(data[:8], "little")
    header = json.loads(data[8:8 + n])
    header["S.succ"]["data_offsets"][1] += 4
    raw = json.dumps(header).encode()
    raw += b" " * (-len(raw) % 8)
    path.write_bytes(len(raw).to_bytes(8, "little") + raw + data[8 + n:])
    with pytest.raises(LibraryError, match=r"is truncated or corrupted: .*offset"):
        load(path)


@pytest.mark.parametrize(
    ("content", "match"),
    [
        pytest.param(os.urandom(4096), r"truncated or not a safetensors file|corrupted", id="random bytes"),
        pytest.param(b"this is not a library at all\n" * 40, r"truncated or not a safetensors file", id="text"),
        pytest.param(b"\x02\x00\x00\x00\x00\x00\x00\x00{}", r"has no ta_torch metadata; it was not written by ta_torch",
                     id="empty header"),
        pytest.param(b"\x04\x00\x00\x00\x00\x00\x00\x00null", r"not a safetensors file|no ta_torch metadata",
                     id="header null"),
        pytest.param(b"\x05\x00\x00\x00\x00\x00\x00\x00[1,2]", r"not a safetensors file|no ta_torch metadata",
                     id="header list"),
    ],
)
def test_garbage_file_is_refused(tmp_path, content, match):
    path = tmp_path / "garbage.safetensors"
    path.write_bytes(content)
    with pytest.raises(LibraryError, match=match):
        load(path)


def test_corrupted_stats_are_refused(saved):
    _, path = saved
    rewrite(path, stats="{not json")
    with pytest.raises(LibraryError, match=r"stats"):
        load(path)


# --- files for another run --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("key", "run"),
    [
        ("partition", {"partition": Partition(1, 1, 1)}),
        ("partition", {"partition": Partition(1, 2, 1)}),
        ("spacing", {"spacing": GridSpacing(dx=0.5, dy=0.25)}),
        ("spacing", {"spacing": GridSpacing(dx=0.25, dy=0.25, dh_deg=5.0)}),
        ("pseudo_reward", {"pseudo": PseudoReward(mode="constant")}),
        ("pseudo_reward", {"pseudo": PseudoReward(base=2.0)}),
        ("learner", {"learner": {**LEARNER, "max_sweeps": 4}}),
        ("learner", {"learner": {"name": "qlearning"}}),
    ],
    ids=lambda v: v if isinstance(v, str) else None,
)
def test_other_run_settings_are_refused(saved, key, run):
    _, path = saved
    with pytest.raises(LibraryError, match=rf"does not match this run: {key} is .* in the file but .* in the run; "
                                            r"re-learn it \(delete the file or set library\.path elsewhere\)"):
        load(path, **run)


@pytest.mark.parametrize(
    ("key", "value", "match"),
    [
        ("format_version", "4", (r"format_version is 4 in the file but 3 in the run; it was written by another "
                                 r"version of ta_torch; re-learn it")),
        ("format_version", "2", r"format_version is 2 in the file"),
        ("dynamics", "0123456789ab", (rf"dynamics is 0123456789ab in the file but {DYNAMICS_VERSION} in the run; "
                                      r"it was made with other simulator dynamics; re-learn it")),
        ("partition", json.dumps({"n_h": 1, "n_u": 5, "n_v": 1}), r"partition is .*\"n_u\": 5"),
        ("spacing", "__dx__", r"spacing is .*\"dx\": 0\.05.* in the file but .*\"dx\": 0\.25"),
        ("pseudo_reward", "__mode__", r"pseudo_reward is .*\"mode\": \"constant\""),
        ("learner", json.dumps({"name": "qlearning"}), r"learner is .*qlearning.* in the file"),
    ],
    ids=["format 4", "format 2", "dynamics", "partition", "spacing", "pseudo_reward", "learner"],
)
def test_other_file_metadata_is_refused(saved, key, value, match):
    """The file's header says another format, dynamics or setting (rewritten in place, tensors untouched)."""
    _, path = saved
    meta = read_metadata(path)
    edits = {
        "__dx__": ("spacing", "dx", 0.05),
        "__mode__": ("pseudo_reward", "mode", "constant"),
    }
    if value in edits:
        field, item, new = edits[value]
        decoded = json.loads(meta[field])
        decoded[item] = new
        value = json.dumps(decoded, sort_keys=True)
    rewrite(path, **{key: value})
    with pytest.raises(LibraryError, match=rf"does not match this run: {match}"):
        load(path)


@pytest.mark.parametrize("key", KEYS)
def test_missing_metadata_key_is_refused(saved, key):
    _, path = saved
    rewrite(path, **{key: None})
    with pytest.raises(LibraryError, match=rf"lacks the metadata key '{key}'; it was not written by ta_torch"):
        load(path)


# --- bad tensors ------------------------------------------------------------------------------------------------


def _bad_tensor(name: str, kind_of_damage: str) -> torch.Tensor | None:
    t = table(make_library(), name).clone()
    if kind_of_damage == "shape":
        return t[..., :-1].contiguous()
    if kind_of_damage == "goals":
        return torch.cat([t, t[:1]]).contiguous()
    if kind_of_damage == "dtype":
        return t.double()
    return None  # missing


@pytest.mark.parametrize("name", ["S.succ", "S.v_true", "L.succ", "L.v_true"])
@pytest.mark.parametrize("damage", ["shape", "goals", "dtype", "missing"])
def test_wrong_tensor_is_refused(saved, name, damage):
    _, path = saved
    rewrite(path, tensors={name: _bad_tensor(name, damage)})
    g = PARTITION.n_cells
    shape = rf"\({rows(name[0])}, {g}\)"
    with pytest.raises(LibraryError, match=rf"tensor {re.escape(name)} should be float32 {shape}, got "):
        load(path)


@pytest.mark.parametrize("name", ["S.succ", "L.v_true"])
@pytest.mark.parametrize("value", [float("nan"), float("inf"), -float("inf")], ids=["nan", "inf", "-inf"])
def test_non_finite_values_are_refused(saved, name, value):
    lib, path = saved
    t = table(lib, name).clone()
    t.view(-1)[t.numel() // 3] = value
    rewrite(path, tensors={name: t})
    with pytest.raises(LibraryError, match=rf"tensor {re.escape(name)} holds NaN or infinite values"):
        load(path)


@pytest.mark.parametrize("damage", ["unsorted", "outside", "fewer"])
def test_a_node_list_that_is_not_the_grids_live_nodes_is_refused(saved, damage):
    lib, path = saved
    nodes = lib.sets["L"].v_true.nodes.to(torch.int32).clone()
    if damage == "unsorted":
        nodes[[0, 1]] = nodes[[1, 0]]
        match = r"tensor L\.nodes is not an ascending list of the grid's \d+ nodes"
    elif damage == "outside":
        nodes[-1] = SPACING.tile_grid(True).n_nodes
        match = r"tensor L\.nodes is not an ascending list"
    else:  # every table of the turn one row short: consistent, but not the grid's live nodes
        rewrite(path, tensors={f"L.{name}": table(lib, f"L.{name}")[:-1].contiguous() for name in ("succ", "v_true")})
        nodes = nodes[:-1].contiguous()
        match = rf"tensor L\.nodes lists {rows('L') - 1} nodes, not the {rows('L')} live nodes of the grid"
    rewrite(path, tensors={"L.nodes": nodes})
    with pytest.raises(LibraryError, match=match):
        load(path)


# --- pickles are never run --------------------------------------------------------------------------------------


class OpensAFile:
    """Unpickling this creates ``marker`` (``open(marker, "w")``): a stand-in for code a pickle can run."""

    def __init__(self, marker: str):
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, "w"))


def test_the_pickle_payload_is_live(tmp_path):
    """Sanity check of the test itself: unpickling the payload does create the marker."""
    marker = tmp_path / "ran"
    pickle.loads(pickle.dumps(OpensAFile(str(marker)))).close()
    assert marker.exists()


@pytest.mark.parametrize("writer", ["pickle", "torch.save"])
@pytest.mark.parametrize("name", ["library", "options.pt", "options.pkl"])
def test_pickle_is_refused_and_never_unpickled(tmp_path, monkeypatch, saved, writer, name):
    _, good = saved
    marker = tmp_path / "code-ran"
    path = good if name == "library" else tmp_path / name  # under the library's own .safetensors name too
    payload = {"S.succ": OpensAFile(str(marker)), "format_version": "1"}
    if writer == "pickle":
        path.write_bytes(pickle.dumps(payload, protocol=pickle.HIGHEST_PROTOCOL))
    else:
        torch.save(payload, path)

    def never(*args, **kwargs):
        raise AssertionError("load_library must never unpickle")

    for module, attr in ((pickle, "load"), (pickle, "loads"), (torch, "load"), (pickle, "Unpickler")):
        monkeypatch.setattr(module, attr, never)
    with pytest.raises(LibraryError, match=r"truncated or not a safetensors file|corrupted|no ta_torch metadata"):
        load(path)
    assert not marker.exists()


# --- atomic writes ----------------------------------------------------------------------------------------------


class Interrupted(Exception):
    pass


@pytest.mark.parametrize("error", [OSError(28, "No space left on device"), Interrupted("killed"), KeyboardInterrupt()],
                         ids=["ENOSPC", "exception", "KeyboardInterrupt"])
def test_interrupted_library_write_keeps_the_previous_file(saved, monkeypatch, error):
    lib, path = saved
    before = path.read_bytes()
    real_save_file = safetensors.torch.save_file
    written = []

    def save_half_then_fail(tensors, filename, metadata=None):
        real_save_file(tensors, filename, metadata=metadata)
        data = Path(filename).read_bytes()
        Path(filename).write_bytes(data[: len(data) // 2])  # the process dies half way through the file
        written.append(filename)
        raise error

    monkeypatch.setattr(ta_torch.store, "save_file", save_half_then_fail)
    with pytest.raises(type(error)):
        save_library(make_library(seed=1), path)
    assert written and Path(written[0]).parent == path.parent  # it did write a temporary file beside the target
    assert path.read_bytes() == before
    assert torch.equal(table(load(path), "L.succ"), table(lib, "L.succ"))
    assert leftovers(path.parent) == []


def test_failed_first_library_write_leaves_nothing(tmp_path, monkeypatch):
    def fail(tensors, filename, metadata=None):
        Path(filename).write_bytes(b"partial")
        raise Interrupted("killed")

    monkeypatch.setattr(ta_torch.store, "save_file", fail)
    path = tmp_path / "libs" / "lib.safetensors"
    with pytest.raises(Interrupted):
        save_library(make_library(), path)
    assert not path.exists() and leftovers(path.parent) == []


def test_library_write_replaces_the_file(saved):
    _, path = saved
    new = make_library(seed=2)
    save_library(new, path)
    assert torch.equal(table(load(path), "S.v_true"), table(new, "S.v_true"))
    assert leftovers(path.parent) == []


@pytest.mark.parametrize("fail_in", ["write_text", "fsync", "replace"])
def test_interrupted_text_write_keeps_the_previous_file(tmp_path, monkeypatch, fail_in):
    path = tmp_path / "results.json"
    atomic_write_text(path, '{"good": true}')
    real_write_text, real_fsync, real_replace = Path.write_text, os.fsync, os.replace

    def write_half(self, text, *args, **kwargs):
        real_write_text(self, text[: len(text) // 2], *args, **kwargs)
        raise Interrupted("killed while writing")

    def fsync_fails(fd):
        raise OSError(5, "Input/output error")

    def replace_fails(src, dst):
        raise OSError(18, "Invalid cross-device link")

    if fail_in == "write_text":
        monkeypatch.setattr(Path, "write_text", write_half)
    elif fail_in == "fsync":
        monkeypatch.setattr(ta_torch.io.os, "fsync", fsync_fails)
    else:
        monkeypatch.setattr(ta_torch.io.os, "replace", replace_fails)
    with pytest.raises((Interrupted, OSError)):
        atomic_write_text(path, '{"good": false, "padding": "' + "x" * 1000 + '"}')
    monkeypatch.setattr(Path, "write_text", real_write_text)
    monkeypatch.setattr(ta_torch.io.os, "fsync", real_fsync)
    monkeypatch.setattr(ta_torch.io.os, "replace", real_replace)
    assert json.loads(path.read_text()) == {"good": True}
    assert leftovers(tmp_path) == []


def test_atomic_write_text_result(tmp_path):
    path = tmp_path / "deep" / "er" / "t.json"
    atomic_write_text(path, "héllo ✓")
    assert path.read_bytes() == "héllo ✓".encode()
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask  # shared like any file, not mkstemp's private 0o600
    atomic_write(path, lambda tmp: tmp.write_bytes(b"two"))
    assert path.read_bytes() == b"two" and leftovers(path.parent) == []
