"""Stored files (``ta_torch.store``): the round trip, every refusal and its message, checksums, the dynamics
version, header-only reads, and the ``list`` / ``prune`` command (``ta_torch.inventory``).

Libraries are built by hand the way ``tests/test_library.py`` builds them (random float32 tensors on a coarse
grid, no learning). Every refusal also checks that the refused file is left exactly as it was.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest
import safetensors.torch
import torch
from test_library import LEARNER, PSEUDO, SPACING, make_library, table

import ta_torch.sim
from ta_torch import inventory, store
from ta_torch.checkpoint import Checkpoint, CheckpointError
from ta_torch.io import TMP_SUFFIX
from ta_torch.library import (
    LibraryError,
    defining_metadata,
    library_fingerprint,
    library_name,
    load_library,
    read_header,
    save_library,
)
from ta_torch.model_keys import entry_band
from ta_torch.option_model import ContextModel, ModelSettings, OptionModelError, model_dir
from ta_torch.partition import Partition

KIND = store.Kind("test", "7", "test file", "delete {path}", store.StoreError)
TINY = Partition(1, 1, 1)
TENSORS = {
    "f32": torch.arange(12, dtype=torch.float32).view(3, 4) / 7,
    "f64": torch.linspace(-1, 1, 5, dtype=torch.float64),
    "mask": torch.tensor([[True, False, True], [False, False, True]]),
    "index": torch.tensor([3, -1, 2**40]),
    "bytes": torch.tensor([0, 255, 7], dtype=torch.uint8),
    "empty": torch.zeros(0, 4),
}


def written(tmp_path: Path, kind: store.Kind = KIND, tensors: dict | None = None, **meta) -> Path:
    path = tmp_path / "file.safetensors"
    store.write(path, kind, TENSORS if tensors is None else tensors, {"note": "hello", **meta})
    return path


def refused(path: Path, match: str, kind: store.Kind = KIND, error=store.StoreError, **read_args) -> None:
    """Reading ``path`` raises ``error`` matching ``match``, and leaves the file exactly as it was."""
    before = path.read_bytes()
    with pytest.raises(error, match=match):
        store.read(path, kind, **read_args)
    assert path.read_bytes() == before


def resave(path: Path, tensors: dict | None = None, **metadata) -> None:
    """Re-save with tensors and metadata entries replaced (``None`` deletes one); the checksums are left as they
    were unless given."""
    with safetensors.safe_open(str(path), "pt") as f:
        meta = dict(f.metadata())
        old = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118 (a safe_open handle is not a dict)
    for target, edits in ((meta, metadata), (old, tensors or {})):
        for key, value in edits.items():
            if value is None:
                target.pop(key)
            else:
                target[key] = value
    safetensors.torch.save_file(old, str(path), metadata=meta)


def flip_byte(path: Path, tensor: str, at: int = 40, bits: int = 1) -> None:
    """Flip ``bits`` of byte ``at`` of ``tensor``'s data (the lowest bit of a float32's lowest byte: a mantissa
    bit, so the value stays finite)."""
    entry = store.parse_header(path, KIND).tensors[tensor]
    data = bytearray(path.read_bytes())
    n = int.from_bytes(data[:8], "little")
    data[8 + n + entry.start + at] ^= bits
    path.write_bytes(bytes(data))


# --- round trip, checksums, dynamics version ----------------------------------------------------------------------


def test_round_trip(tmp_path):
    path = written(tmp_path)
    header, back = store.read(path, KIND, {"f32": ((3, 4), torch.float32), "mask": ((2, 3), torch.bool)},
                              finite=["f32", "f64"])
    assert set(back) == set(TENSORS) and all(torch.equal(back[k], v) for k, v in TENSORS.items())
    assert all(back[k].dtype == v.dtype for k, v in TENSORS.items())
    meta = header.metadata
    assert meta["ta_torch_kind"] == "test" and meta["format_version"] == "7" and meta["note"] == "hello"
    assert meta["dynamics"] == ta_torch.sim.DYNAMICS_VERSION
    sums = json.loads(meta["checksums"])
    assert sums == header.checksums and set(sums) == set(TENSORS)
    assert sums["mask"] == hashlib.sha256(bytes([1, 0, 1, 0, 0, 1])).hexdigest()
    assert sums["f32"] == hashlib.sha256(TENSORS["f32"].numpy().tobytes()).hexdigest()
    assert header.tensors["f32"].shape == (3, 4) and header.tensors["mask"].dtype == "BOOL"
    assert [p.name for p in tmp_path.iterdir()] == ["file.safetensors"]  # atomic: no temporary file left


def test_checksums_see_every_byte_and_in_place_changes():
    mask = torch.zeros(1000, dtype=torch.bool)
    before = store.tensor_checksum(mask)
    mask[999] = True
    assert store.tensor_checksum(mask, cached=True) != before  # the cache follows the version counter
    assert store.tensor_checksum(torch.zeros(3)) != store.tensor_checksum(torch.zeros(3, dtype=torch.float64))
    strided = torch.arange(20.0).view(4, 5).t()
    assert store.tensor_checksum(strided) == store.tensor_checksum(strided.contiguous())


def test_dynamics_version_covers_the_simulator_constants():
    version, definition = ta_torch.sim.DYNAMICS_VERSION, ta_torch.sim.DYNAMICS_DEFINITION
    assert re.fullmatch(r"[0-9a-f]{12}", version) and ta_torch.sim.dynamics_version(definition) == version
    for key in ("eps", "start_x", "half_width", "turn_centre_y", "revision"):
        assert ta_torch.sim.dynamics_version({**definition, key: 0.123}) != version, key
    changed = {**definition, "dynamics": {**definition["dynamics"], "max_speed": 0.5}}
    assert ta_torch.sim.dynamics_version(changed) != version


def test_other_dynamics_change_the_library_name_and_model_directory(monkeypatch):
    lib = make_library(TINY)
    meta = defining_metadata(SPACING, TINY, PSEUDO, LEARNER)
    name, directory = library_name(meta), model_dir(Path("x.safetensors"), lib, ModelSettings())
    monkeypatch.setattr(ta_torch.sim, "DYNAMICS_VERSION", "0123456789ab")
    assert library_name(defining_metadata(SPACING, TINY, PSEUDO, LEARNER)) != name
    assert model_dir(Path("x.safetensors"), lib, ModelSettings()) != directory


def test_write_refuses_bad_metadata(tmp_path):
    with pytest.raises(TypeError, match=r"metadata 'n' must be a string, got int"):
        store.write(tmp_path / "f.safetensors", KIND, TENSORS, {"n": 3})
    with pytest.raises(ValueError, match=r"metadata 'format_version' is '6', but the store writes '7'"):
        store.write(tmp_path / "f.safetensors", KIND, TENSORS, {"format_version": "6"})
    assert list(tmp_path.iterdir()) == []


# --- refusals -----------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("cut", [0, 5, 8, "header", "one tensor", "all but one"])
def test_truncated_file_is_refused(tmp_path, cut):
    path = written(tmp_path)
    data = path.read_bytes()
    header = 8 + int.from_bytes(data[:8], "little")
    length = {"header": header, "one tensor": header + 8, "all but one": len(data) - 1}.get(cut, cut)
    path.write_bytes(data[:length])
    refused(path, rf"^test file {re.escape(str(path))} is truncated.*; delete {re.escape(str(path))}$")


@pytest.mark.parametrize(
    ("content", "match"),
    [
        (b"plain text, not a stored file\n" * 10, r"is truncated or not a safetensors file \(header length \d+\)"),
        (b"\x04\x00\x00\x00\x00\x00\x00\x00}}}}", r"is corrupted: its header is not valid JSON"),
        (b"\x05\x00\x00\x00\x00\x00\x00\x00[1,2]", r"is not a safetensors file: its header is JSON list"),
        (b"\x02\x00\x00\x00\x00\x00\x00\x00{}", r"has no ta_torch metadata; it was not written by ta_torch"),
    ],
    ids=["text", "bad JSON", "JSON list", "no metadata"],
)
def test_not_a_stored_file_is_refused(tmp_path, content, match):
    path = tmp_path / "f.safetensors"
    path.write_bytes(content)
    refused(path, match)


def test_a_file_without_the_store_keys_is_refused(tmp_path):
    path = tmp_path / "f.safetensors"
    safetensors.torch.save_file({"x": torch.zeros(2)}, str(path), metadata={"note": "someone else's"})
    refused(path, r"lacks the metadata key 'ta_torch_kind'; it was not written by ta_torch")


def test_a_file_of_another_kind_is_refused(tmp_path):
    path = written(tmp_path)
    other = dataclasses.replace(KIND, name="checkpoint", label="checkpoint", error=CheckpointError)
    refused(path, r"^checkpoint .* is a test file, not a checkpoint file \(ta_torch_kind 'test'\)", kind=other,
            error=CheckpointError)


def test_a_file_of_another_format_version_is_refused(tmp_path):
    path = written(tmp_path, dataclasses.replace(KIND, format_version="6"))
    refused(path, r"does not match this run: format_version is 6 in the file but 7 in the run; it was written by "
                  r"another version of ta_torch; delete ")


def test_a_file_for_other_dynamics_is_refused(tmp_path, monkeypatch):
    monkeypatch.setattr(ta_torch.sim, "DYNAMICS_VERSION", "0123456789ab")
    path = written(tmp_path)
    monkeypatch.undo()
    refused(path, rf"does not match this run: dynamics is 0123456789ab in the file but "
                  rf"{ta_torch.sim.DYNAMICS_VERSION} in the run; it was made with other simulator dynamics")


@pytest.mark.parametrize("key", store.STORE_KEYS[1:])
def test_a_missing_store_key_is_refused(tmp_path, key):
    path = written(tmp_path)
    resave(path, **{key: None})
    refused(path, rf"lacks the metadata key '{key}'; it was not written by ta_torch")


@pytest.mark.parametrize(
    ("checksums", "match"),
    [
        ("not json", r"its checksums metadata is not a JSON object of tensor digests"),
        (json.dumps([1, 2]), r"its checksums metadata is not a JSON object of tensor digests"),
        ("__drop mask__", r"its checksums do not list tensor mask"),
        ("__add ghost__", r"its checksums list tensor ghost, which it does not hold"),
    ],
    ids=["not JSON", "a list", "tensor unlisted", "extra name"],
)
def test_bad_checksums_metadata_is_refused(tmp_path, checksums, match):
    path = written(tmp_path)
    sums = store.parse_header(path, KIND).checksums
    if checksums == "__drop mask__":
        checksums = json.dumps({k: v for k, v in sums.items() if k != "mask"})
    elif checksums == "__add ghost__":
        checksums = json.dumps({**sums, "ghost": "00"})
    resave(path, checksums=checksums)
    refused(path, match)


@pytest.mark.parametrize(
    ("expected", "match"),
    [
        ({"ghost": ((1,), torch.float32)}, r"tensor ghost should be float32 \(1,\), got nothing \(the file lacks it\)"),
        ({"f32": ((4, 3), torch.float32)}, r"tensor f32 should be float32 \(4, 3\), got float32 \(3, 4\)"),
        ({"f32": ((3, 4), torch.float64)}, r"tensor f32 should be float64 \(3, 4\), got float32 \(3, 4\)"),
        ({"mask": ((2, 3), torch.uint8)}, r"tensor mask should be uint8 \(2, 3\), got bool \(2, 3\)"),
    ],
    ids=["missing", "shape", "dtype", "bool"],
)
def test_a_tensor_other_than_expected_is_refused(tmp_path, expected, match):
    path = written(tmp_path)
    refused(path, rf"does not hold what this run expects: {match}; delete", expected=expected)


@pytest.mark.parametrize("value", [float("nan"), float("inf")], ids=["nan", "inf"])
def test_non_finite_values_are_refused_where_asked(tmp_path, value):
    bad = TENSORS["f64"].clone()
    bad[2] = value
    path = written(tmp_path, tensors={**TENSORS, "f64": bad})
    refused(path, r"is unusable: tensor f64 holds NaN or infinite values", finite=["f32", "f64"])
    assert not torch.isfinite(store.read(path, KIND, finite=["f32"])[1]["f64"][2])  # not asked for: read as it is


@pytest.mark.parametrize("name", ["f32", "mask", "index", "bytes"])
def test_a_flipped_byte_is_refused_naming_its_tensor(tmp_path, name):
    path = written(tmp_path)
    flip_byte(path, name, at=1)
    store.read_header(path, KIND)  # the file still decodes: only the checksum tells
    refused(path, rf"is corrupted: tensor {name} does not match its checksum")


def test_the_checksum_is_checked_before_finiteness(tmp_path):
    path = written(tmp_path, tensors={"x": torch.ones(4)})
    flip_byte(path, "x", at=7, bits=0x40)  # element 1: 1.0 (0x3f800000) -> inf (0x7f800000)
    assert torch.isinf(safetensors.torch.load_file(str(path))["x"][1])
    refused(path, r"tensor x does not match its checksum", finite=["x"])


def test_a_legacy_file_of_a_kind_is_stale(tmp_path):
    """A library written before the store (format 1: no ta_torch_kind, no checksums) is refused as another format."""
    path = tmp_path / "old.safetensors"
    lib = make_library(TINY)
    meta = {**defining_metadata(SPACING, TINY, PSEUDO, LEARNER), "format_version": "1"}
    meta["dynamics"] = json.dumps(ta_torch.sim.DYNAMICS, sort_keys=True)
    safetensors.torch.save_file({"S.q": table(lib, "S.succ")}, str(path), metadata=meta)
    refused(path, r"^option library .* does not match this run: format_version is 1 in the file but 3 in the run; "
                  r"it was written by another version of ta_torch; re-learn it", kind=ta_torch.library.STORE_KIND,
            error=LibraryError)


# --- a real library file ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["L.succ", "S.v_true"])
def test_a_flipped_byte_in_a_real_library_is_refused_and_the_file_kept(tmp_path, name):
    lib = make_library(TINY)
    path = tmp_path / library_name(defining_metadata(SPACING, TINY, PSEUDO, LEARNER))
    save_library(lib, path)
    flip_byte(path, name)  # a byte of the compressed table
    damaged = path.read_bytes()
    header = read_header(path)  # still a well-formed library: only the checksum tells
    assert header.stored_as(name) == ("F32", tuple(table(lib, name).shape))
    with pytest.raises(LibraryError, match=rf"^option library {re.escape(str(path))} is corrupted: tensor "
                                           rf"{re.escape(name)} does not match its checksum .*; re-learn it"):
        load_library(path, SPACING, TINY, PSEUDO, LEARNER, lazy=False)
    assert path.read_bytes() == damaged and sorted(p.name for p in tmp_path.iterdir()) == [path.name]


def test_the_header_alone_gives_the_library_fingerprint(tmp_path, monkeypatch):
    lib = make_library(TINY)
    path = tmp_path / "lib.safetensors"
    save_library(lib, path)

    def no_tensors(*args, **kwargs):
        raise AssertionError("reading a header must not read tensors")

    monkeypatch.setattr(store.Reader, "tensor", no_tensors)
    monkeypatch.setattr(store.Reader, "__init__", no_tensors)
    header = read_header(path)
    assert library_fingerprint(header) == library_fingerprint(lib)
    monkeypatch.undo()
    loaded = load_library(path, SPACING, TINY, PSEUDO, LEARNER)
    assert library_fingerprint(loaded) == library_fingerprint(lib)
    lib.fingerprint = None  # from the tensors in memory: their content checksums are the file's
    assert library_fingerprint(lib) == library_fingerprint(header)
    relearned = make_library(TINY, seed=1)
    relearned.stats = dict(lib.stats)  # the same stats: only the checksums tell the two apart
    assert library_fingerprint(relearned) != library_fingerprint(lib)


# --- option models and checkpoints --------------------------------------------------------------------------------


def _context_model(lib) -> ContextModel:
    model = ContextModel("SF", lib, ModelSettings())
    local, key = entry_band(model.grid)
    model.add(local[:3], key[:3])
    return model


def test_a_damaged_option_model_is_refused_naming_its_tensor(tmp_path):
    lib = make_library(TINY)
    path = tmp_path / "SF.safetensors"
    _context_model(lib).save(path, "fp", {"cpu_s": 0.1})
    back, stats = ContextModel.load(path, "SF", lib, "fp", ModelSettings())
    assert len(back.outcomes) == 3 and stats == {"cpu_s": 0.1}
    flip_byte(path, "next_offset", at=3)
    with pytest.raises(OptionModelError, match=rf"tensor next_offset does not match its checksum .*; delete "
                                               rf"{re.escape(str(tmp_path))} to rebuild the option model"):
        ContextModel.load(path, "SF", lib, "fp", ModelSettings())


def test_checkpoint_round_trip_and_refusals(tmp_path):
    path = tmp_path / "flat-abc.safetensors"
    ckpt = Checkpoint(path, key="abc")
    tensors = {"q": torch.rand(4, 9), "seen": torch.rand(4, 9) > 0.5, "generator": torch.Generator().get_state()}
    ckpt.save(tensors, {"step": 7})
    back, state = ckpt.load()
    assert state == {"step": 7} and all(torch.equal(back[k], v) for k, v in tensors.items())
    before = path.read_bytes()
    with pytest.raises(CheckpointError, match=r"was written by another run configuration; delete it"):
        Checkpoint(path, key="other").load()
    flip_byte(path, "seen", at=2)
    with pytest.raises(CheckpointError, match=r"tensor seen does not match its checksum"):
        ckpt.load()
    path.write_bytes(before)
    resave(path, format_version="1")
    with pytest.raises(CheckpointError, match=r"format_version is 1 in the file but 2 in the run.*start the stage"):
        ckpt.load()
    assert path.exists()


# --- list and prune -----------------------------------------------------------------------------------------------


@pytest.fixture
def libraries(tmp_path) -> dict[str, Path]:
    """A library directory after a re-learn: the current library and model, the model of the library it replaced,
    a format-3 model of the current library, a model whose library is gone, a format-1 library, a foreign file, an
    old and a fresh temporary file; and a checkpoint directory with a current checkpoint."""
    d, settings = tmp_path / "libraries", ModelSettings()
    lib_path = d / library_name(defining_metadata(SPACING, TINY, PSEUDO, LEARNER))
    paths = {"library": lib_path}
    earlier = make_library(TINY, seed=0)
    save_library(earlier, lib_path)
    paths["earlier model"] = model_dir(lib_path, earlier, settings)
    _context_model(earlier).save(paths["earlier model"] / "SF.safetensors", library_fingerprint(earlier), {})
    current = make_library(TINY, seed=1)  # re-learned: same name, other tensors and stats
    current.stats = {**current.stats, "cpu_s": 2.5}
    save_library(current, lib_path)
    paths["model"] = model_dir(lib_path, current, settings)
    _context_model(current).save(paths["model"] / "SF.safetensors", library_fingerprint(read_header(lib_path)), {})
    paths["format-3 model"] = lib_path.with_name(f"{lib_path.stem}.model-0123456789ab")
    paths["format-3 model"].mkdir()
    old_model = {"format_version": "3", "context": "SF", "library": library_fingerprint(current), "settings": "{}"}
    safetensors.torch.save_file({"keys": torch.zeros(1, dtype=torch.long)},
                                str(paths["format-3 model"] / "SF.safetensors"), metadata=old_model)
    paths["orphan model"] = d / "options-9x9x9-gone.model-abc"
    _context_model(current).save(paths["orphan model"] / "SF.safetensors", "fp", {})
    paths["old library"] = d / "options-1x1x1-old.safetensors"
    old_meta = {**defining_metadata(SPACING, TINY, PSEUDO, LEARNER), "format_version": "1", "dynamics": "{}"}
    safetensors.torch.save_file({"S.q": table(current, "S.succ")}, str(paths["old library"]), metadata=old_meta)
    paths["foreign"] = d / "someone-else.safetensors"
    safetensors.torch.save_file({"x": torch.zeros(3)}, str(paths["foreign"]), metadata={"note": "not ours"})
    paths["old tmp"] = d / f".{lib_path.name}.abc123{TMP_SUFFIX}"
    paths["old tmp"].write_bytes(b"x" * 1000)
    os.utime(paths["old tmp"], (time.time() - 2 * inventory.TMP_STALE_S,) * 2)
    paths["fresh tmp"] = d / f".{lib_path.name}.def456{TMP_SUFFIX}"
    paths["fresh tmp"].write_bytes(b"being written")
    paths["checkpoints"] = tmp_path / "checkpoints"
    paths["checkpoint"] = paths["checkpoints"] / "flat-abc.safetensors"
    Checkpoint(paths["checkpoint"], key="abc").save({"q": torch.zeros(2)}, {"step": 1})
    paths["dir"] = d
    return paths


PRUNED = ("earlier model", "format-3 model", "orphan model", "old library", "old tmp")
KEPT = ("library", "model", "foreign", "fresh tmp", "checkpoint")


def _tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _run(*argv: str) -> str:
    out = io.StringIO()
    entries = inventory.scan(Path(argv[1]), Path(argv[2]))
    if argv[0] == "list":
        inventory.list_command(entries, out)
    else:
        inventory.prune_command(entries, "--dry-run" in argv, out)
    return out.getvalue()


def test_list_judges_every_file(libraries):
    entries = {e.path: e for e in inventory.scan(libraries["dir"], libraries["checkpoints"])}
    states = {name: entries[libraries[name]].state for name in (*PRUNED, *KEPT)}
    assert states == {"earlier model": "stale", "format-3 model": "stale", "orphan model": "stale",
                      "old library": "stale", "old tmp": "temporary", "library": "current", "model": "current",
                      "foreign": "unusable", "fresh tmp": "temporary", "checkpoint": "current"}
    assert {name for name in (*PRUNED, *KEPT) if entries[libraries[name]].prunable} == set(PRUNED)
    assert entries[libraries["library"]].detail == "1x1x1 value_iteration"
    assert "built from an earlier library" in entries[libraries["earlier model"]].detail
    assert "is gone" in entries[libraries["orphan model"]].detail
    assert "SF.safetensors does not match this run: format_version is 3" in entries[libraries["format-3 model"]].detail
    text = _run("list", str(libraries["dir"]), str(libraries["checkpoints"]))
    assert re.search(rf"current +{re.escape(str(libraries['model']))}/  \d+\.\d\d MiB  option model: SF: built from",
                     text)
    assert "can be pruned (python -m ta_torch.inventory prune)" in text


def test_prune_dry_run_removes_nothing(libraries):
    before = _tree(libraries["dir"].parent)
    text = _run("prune", str(libraries["dir"]), str(libraries["checkpoints"]), "--dry-run")
    assert _tree(libraries["dir"].parent) == before
    assert text.count("would remove") == len(PRUNED) and re.search(r"would free \d+\.\d\d MiB\n$", text)


def test_prune_removes_only_what_can_never_be_used(libraries):
    entries = inventory.scan(libraries["dir"], libraries["checkpoints"])
    expected = sum(e.size for e in entries if e.prunable)
    text = _run("prune", str(libraries["dir"]), str(libraries["checkpoints"]))
    assert text.count("removed") == len(PRUNED) and text.endswith(f"freed {expected / 2**20:.2f} MiB\n")
    assert not any(libraries[name].exists() for name in PRUNED)
    assert all(libraries[name].exists() for name in KEPT)
    lib = load_library(libraries["library"], SPACING, TINY, PSEUDO, LEARNER)  # the current pair still loads
    ContextModel.load(libraries["model"] / "SF.safetensors", "SF", lib, library_fingerprint(lib), ModelSettings())
    again = _run("prune", str(libraries["dir"]), str(libraries["checkpoints"]))
    assert "removed" not in again and again.endswith("freed 0.00 MiB\n")


def test_the_command_line(libraries):
    cmd = [sys.executable, "-m", "ta_torch.inventory", "prune", str(libraries["dir"]), "--checkpoints",
           str(libraries["checkpoints"]), "--dry-run"]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(
        Path(__file__).parents[1])}).stdout
    assert out.count("would remove") == len(PRUNED) and libraries["earlier model"].exists()


# --- compressed tensors -------------------------------------------------------------------------------------------


def test_compressed_tensors_round_trip_bit_for_bit_and_keep_their_content_checksums(tmp_path):
    smooth = torch.arange(20_000, dtype=torch.float32).view(200, 100) / 7  # compressible, like value tables
    tensors = {**TENSORS, "smooth": smooth, "noise": torch.rand(500, generator=torch.Generator().manual_seed(0))}
    path = tmp_path / "c.safetensors"
    store.write(path, KIND, tensors, {"note": "x"}, compress=["smooth", "noise", "f64", "mask", "index", "empty"],
                workers=2)
    header, back = store.read(path, KIND, {"smooth": ((200, 100), torch.float32)})
    assert all(torch.equal(back[k], v) and back[k].dtype == v.dtype for k, v in tensors.items())
    assert header.stored_as("smooth") == ("F32", (200, 100)) and header.tensors["smooth"].dtype == "U8"
    assert header.nbytes("smooth") < smooth.numel() * 4 / 2  # the byte planes of smooth values compress
    assert store.content_checksums(header) == store.checksums(tensors)  # what the tensors hold, not how stored
    assert header.checksums["smooth"] != store.content_checksums(header)["smooth"]
    with pytest.raises(store.StoreError, match=r"tensor smooth should be float32 \(100, 200\), got float32 \(200, 100\)"):
        store.read(path, KIND, {"smooth": ((100, 200), torch.float32)})


@pytest.mark.parametrize("damage", ["not json", "unknown tensor", "short planes", "codec"])
def test_bad_encodings_metadata_is_refused(tmp_path, damage):
    path = tmp_path / "c.safetensors"
    store.write(path, KIND, {"x": torch.arange(1000.0)}, {"note": "x"}, compress=["x"])
    encodings = json.loads(store.parse_header(path, KIND).metadata["encodings"])
    if damage == "not json":
        value = "{nope"
    elif damage == "unknown tensor":
        value = json.dumps({**encodings, "ghost": encodings["x"]})
    elif damage == "short planes":
        encodings["x"]["planes"][0][0] -= 1
        value = json.dumps(encodings)
    else:
        encodings["x"]["codec"] = "lz4"
        value = json.dumps(encodings)
    resave(path, encodings=value)
    refused(path, r"is corrupted: its encodings metadata does not describe")


def test_a_reader_refuses_a_file_rewritten_since_its_header_was_read(tmp_path):
    path = written(tmp_path)
    header = store.read_header(path, KIND)
    store.write(path, KIND, {**TENSORS, "f32": TENSORS["f32"] + 1}, {"note": "rewritten"})
    with pytest.raises(store.StoreError, match=r"changed while it was being read"):
        store.Reader(header, KIND)
