"""Every stored file (option libraries, option models, checkpoints): writing, reading, versions and checks.

A stored file is a safetensors file (never pickle) whose string metadata carry, besides what its owner stores:
- ``ta_torch_kind``: ``library``, ``option_model`` or ``checkpoint`` (see ``Kind``);
- ``format_version``: the layout version of that kind;
- ``dynamics``: ``sim.DYNAMICS_VERSION``, the digest of everything the simulator's dynamics depend on;
- ``checksums``: a JSON object {tensor name: sha256 hex digest of the tensor's bytes}.

Writes are atomic (``io.atomic_write``). Reading refuses, with one line that names the file, the problem and
what to do, a file that is truncated or not safetensors, of another kind, format version or dynamics, without
ta_torch metadata, missing a tensor or holding one of another shape or dtype (when the caller says what it
expects), holding NaN or infinite values (where the caller asks for finite ones), or whose tensor bytes do not
match their checksum. A refused file is never overwritten or removed. The header alone (metadata, tensor
shapes) is read without reading any tensor: ``read_header``; a ``Reader`` then reads single tensors when they are
first needed (``read_tensors`` reads them all).

**Compressed tensors.** ``write(..., compress=names)`` stores those tensors losslessly compressed
(``ta_torch.codec``): the tensor's bytes split into byte planes (every element's first byte, then every second
byte, ...), each plane a zlib stream (or raw where zlib would not shrink it), all in one ``uint8`` tensor. The
``encodings`` metadata records, per such tensor, the codec, its dtype and shape, each plane's length and the
checksum of its decoded bytes (its *content* checksum, which ``content_checksums`` gives for every tensor). The
``checksums`` are those of the bytes stored, so a damaged file is refused before anything is decoded.

``python -m ta_torch.inventory list|prune`` lists the stored files and removes those that can never be used again.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import weakref
import zlib
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import torch
from safetensors.torch import save_file

import ta_torch.sim
from ta_torch.codec import CODE_DTYPES, CODEC, DTYPE_CODES, Encoding, content_digest, decode_planes, encode
from ta_torch.errors import UserError
from ta_torch.io import atomic_write

STORE_KEYS = ("ta_torch_kind", "format_version", "dynamics", "checksums")
MAX_HEADER = 100_000_000  # bytes; safetensors' own bound
# safetensors dtype codes: bytes per element (the torch dtypes callers name: ``codec.DTYPE_CODES``)
ITEM_BYTES = {"BOOL": 1, "U8": 1, "I8": 1, "F8_E5M2": 1, "F8_E4M3": 1, "I16": 2, "U16": 2, "F16": 2, "BF16": 2,
              "I32": 4, "U32": 4, "F32": 4, "I64": 8, "U64": 8, "F64": 8}
_CODE_NAMES = {code: str(dtype).removeprefix("torch.") for dtype, code in DTYPE_CODES.items()}
ENCODINGS = "encodings"  # metadata key of the compressed tensors (see the module docstring)
READ_BYTES = 1 << 23  # bytes read at once


class StoreError(UserError, ValueError):
    """A stored file that cannot be used; the message names the file, the problem and what to do."""


@dataclass(frozen=True)
class Kind:
    """One kind of stored file.

    Attributes:
        name: the ``ta_torch_kind`` metadata value.
        format_version: the current layout version of this kind; a file of another version is refused.
        label: how messages name such a file ("option library").
        remedy: what to do with a refused file; ``{path}`` and ``{parent}`` are filled in.
        error: the ``StoreError`` subclass raised for this kind.
        legacy_keys: metadata keys that mark a file of this kind written before the store (no ``ta_torch_kind``).
    """

    name: str
    format_version: str
    label: str
    remedy: str
    error: type[StoreError] = StoreError
    legacy_keys: tuple[str, ...] = ()

    def fail(self, path: Path, problem: str) -> StoreError:
        """The error for ``path``: ``"<label> <path> <problem>; <remedy>"``."""
        remedy = self.remedy.format(path=path, parent=Path(path).parent)
        return self.error(f"{self.label} {path} {problem}; {remedy}")


class TensorEntry(NamedTuple):
    """One tensor in a header: dtype code (``"F32"``), shape, byte range in the data section."""

    dtype: str
    shape: tuple[int, ...]
    start: int
    end: int


@dataclass(frozen=True)
class Header:
    """A stored file's header, read without its tensors.

    Attributes:
        path: the file.
        metadata: every metadata string.
        tensors: name -> ``TensorEntry``.
        checksums: the parsed ``checksums`` metadata; None when absent or not a JSON object of strings.
        size: the file's size in bytes.
    """

    path: Path
    metadata: dict[str, str]
    tensors: dict[str, TensorEntry]
    checksums: dict[str, str] | None
    size: int
    data_start: int = 0  # where the tensors' bytes begin in the file
    digest: str = ""  # sha256 of the header's bytes (a ``Reader`` checks the file still holds them)
    encodings: dict[str, Encoding] = field(default_factory=dict)

    def stored_as(self, name: str) -> tuple[str, tuple[int, ...]]:
        """``(dtype code, shape)`` of tensor ``name`` as it reads (decoded, for a compressed one)."""
        enc = self.encodings.get(name)
        if enc is not None:
            return enc.dtype, enc.shape
        entry = self.tensors[name]
        return entry.dtype, entry.shape

    def nbytes(self, name: str) -> int:
        """Bytes tensor ``name`` takes on disk."""
        entry = self.tensors[name]
        return entry.end - entry.start


class Problem(NamedTuple):
    """Why a header cannot be used: ``text`` follows the file's name in the message; ``stale`` is True for a file of
    this kind written for another format version or other dynamics (it can never be used again)."""

    text: str
    stale: bool


# -- checksums -----------------------------------------------------------------------------------------------------

_MEMO: dict[int, tuple[weakref.ref, int, str]] = {}  # id(tensor) -> (tensor, version counter, digest)


def tensor_checksum(t: torch.Tensor, cached: bool = False) -> str:
    """sha256 hex digest of a tensor's bytes (any dtype, bool included).

    ``cached=True`` reuses the digest last computed for this very tensor object when it has not been modified in
    place since (its version counter); reads and writes always hash afresh.
    """
    hit = _MEMO.get(id(t))
    if cached and hit is not None and hit[0]() is t and hit[1] == t._version:
        return hit[2]
    digest = content_digest(t)
    key = id(t)
    _MEMO[key] = (weakref.ref(t, lambda _, key=key: _MEMO.pop(key, None)), t._version, digest)
    return digest


def checksums(tensors: dict[str, torch.Tensor], cached: bool = False) -> dict[str, str]:
    """The content checksum of every tensor (what ``content_checksums`` reads back from a file)."""
    return {name: tensor_checksum(t, cached) for name, t in sorted(tensors.items())}


def content_checksums(header: Header) -> dict[str, str]:
    """The checksum of every tensor's decoded bytes, from the header alone (``checksums`` of the tensors read)."""
    sums = dict(header.checksums or {})
    for name, enc in header.encodings.items():
        sums[name] = enc.content
    return dict(sorted(sums.items()))


# -- writing -------------------------------------------------------------------------------------------------------


def write(path: Path, kind: Kind, tensors: dict[str, torch.Tensor], metadata: dict[str, str],
          compress: Iterable[str] = (), workers: int = 1) -> None:
    """Write ``tensors`` and the string ``metadata`` atomically, adding the store's keys (``STORE_KEYS``); the
    tensors named in ``compress`` are stored compressed (see the module docstring), on ``workers`` threads."""
    for key, value in metadata.items():
        if not isinstance(value, str):
            raise TypeError(f"store.write: metadata {key!r} must be a string, got {type(value).__name__}")
    own = {"ta_torch_kind": kind.name, "format_version": kind.format_version, "dynamics": ta_torch.sim.DYNAMICS_VERSION}
    for key, value in own.items():
        if key in metadata and metadata[key] != value:
            raise ValueError(f"store.write: metadata {key!r} is {metadata[key]!r}, but the store writes {value!r}")
    for key in ("checksums", ENCODINGS):
        if key in metadata:
            raise ValueError(f"store.write: metadata {key!r} is the store's own; leave it out")
    compress = sorted(set(compress))
    for name in compress:
        if name not in tensors:
            raise ValueError(f"store.write: cannot compress {name!r}, which is not among the tensors")
    encoded = encode({name: tensors[name] for name in compress}, workers)
    stored = {name: encoded[name][0] if name in encoded else t for name, t in tensors.items()}
    meta = {**metadata, **own, "checksums": json.dumps(checksums(stored), sort_keys=True)}
    if encoded:
        meta[ENCODINGS] = json.dumps({name: enc.to_json() for name, (_, enc) in sorted(encoded.items())},
                                     sort_keys=True)
    contiguous = {name: t.contiguous() for name, t in stored.items()}
    atomic_write(Path(path), lambda tmp: save_file(contiguous, str(tmp), metadata=meta))


# -- reading -------------------------------------------------------------------------------------------------------


def parse_header(path: Path, kind: Kind) -> Header:
    """The header of a safetensors file, checked for structure only (not for kind, version or dynamics)."""
    path = Path(path)
    try:
        size = path.stat().st_size
        with open(path, "rb") as f:
            head = f.read(8)
            if len(head) < 8:
                raise kind.fail(path, "is truncated (shorter than its 8-byte header length)")
            n = int.from_bytes(head, "little")
            if n <= 0 or n > MAX_HEADER or n > size - 8:
                raise kind.fail(path, f"is truncated or not a safetensors file (header length {n})")
            head_bytes = f.read(n)
            raw = json.loads(head_bytes)
    except OSError as err:
        raise kind.fail(path, f"cannot be read ({err})") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise kind.fail(path, f"is corrupted: its header is not valid JSON ({err})") from None
    if not isinstance(raw, dict):
        raise kind.fail(path, f"is not a safetensors file: its header is JSON {type(raw).__name__}, not an object")
    meta = raw.pop("__metadata__", None)
    if not isinstance(meta, dict) or not all(isinstance(v, str) for v in meta.values()):
        raise kind.fail(path, "has no ta_torch metadata; it was not written by ta_torch")
    tensors = {name: _entry(path, kind, name, value) for name, value in raw.items()}
    need = max((t.end for t in tensors.values()), default=0)
    if 8 + n + need > size:
        raise kind.fail(path, f"is truncated or corrupted: its tensors need {need} bytes after the header, "
                              f"the file holds {size - 8 - n}")
    if 8 + n + need < size:
        raise kind.fail(path, f"is corrupted: {size - 8 - n - need} bytes follow its last tensor")
    try:
        sums = json.loads(meta.get("checksums", ""))
    except json.JSONDecodeError:
        sums = None
    if not (isinstance(sums, dict) and all(isinstance(v, str) for v in sums.values())):
        sums = None
    encodings = _encodings(path, kind, meta, tensors)
    return Header(path, meta, tensors, sums, size, 8 + n, hashlib.sha256(head_bytes).hexdigest(), encodings)


def _encodings(path: Path, kind: Kind, meta: dict, tensors: dict[str, TensorEntry]) -> dict[str, Encoding]:
    if ENCODINGS not in meta:
        return {}
    bad = kind.fail(path, "is corrupted: its encodings metadata does not describe its compressed tensors")
    try:
        raw = json.loads(meta[ENCODINGS])
    except json.JSONDecodeError:
        raise bad from None
    if not isinstance(raw, dict):
        raise bad
    out = {}
    for name, e in raw.items():
        entry = tensors.get(name)
        try:
            ok = (entry is not None and entry.dtype == "U8" and e["codec"] == CODEC and e["dtype"] in ITEM_BYTES
                  and isinstance(e["content"], str) and all(isinstance(i, int) and i >= 0 for i in e["shape"])
                  and len(e["planes"]) == ITEM_BYTES[e["dtype"]]
                  and all(isinstance(n, int) and n >= 0 and isinstance(z, bool) for n, z in e["planes"])
                  and sum(n for n, _ in e["planes"]) == entry.end - entry.start)
        except (KeyError, TypeError, ValueError):
            ok = False
        if not ok:
            raise kind.fail(path, f"is corrupted: its encodings metadata does not describe tensor {name}")
        out[name] = Encoding(e["dtype"], tuple(e["shape"]), tuple((n, z) for n, z in e["planes"]), e["content"])
    return out


def _entry(path: Path, kind: Kind, name: str, value) -> TensorEntry:
    bad = kind.fail(path, f"is corrupted: its header entry for tensor {name} is not a safetensors tensor entry")
    if not isinstance(value, dict):
        raise bad
    dtype, shape, offsets = value.get("dtype"), value.get("shape"), value.get("data_offsets")
    ints = isinstance(shape, list) and isinstance(offsets, list) and len(offsets) == 2 and all(
        isinstance(i, int) and i >= 0 for i in [*shape, *offsets])
    if dtype not in ITEM_BYTES or not ints:
        raise bad
    entry = TensorEntry(dtype, tuple(shape), offsets[0], offsets[1])
    want = math.prod(entry.shape) * ITEM_BYTES[dtype]
    if entry.end - entry.start != want:
        raise kind.fail(path, f"is truncated or corrupted: tensor {name}'s data_offsets {offsets} hold "
                              f"{entry.end - entry.start} bytes, but {_describe(dtype, entry.shape)} needs {want}")
    return entry


def _describe(code: str, shape: tuple[int, ...]) -> str:
    return f"{_CODE_NAMES.get(code, code)} {tuple(shape)}"


def problem(header: Header, kind: Kind) -> Problem | None:
    """What makes ``header`` unusable as a current file of ``kind`` (None: nothing)."""
    meta, version = header.metadata, kind.format_version
    found = meta.get("ta_torch_kind")
    if found is None and kind.legacy_keys and all(k in meta for k in kind.legacy_keys):
        was = meta.get("format_version")
        if was is None:
            return Problem(f"was written by an earlier version of ta_torch (no format_version; this one reads "
                           f"format {version})", True)
        if was != version:
            return _format_problem(was, version)
    if found is None:
        return _lacks("ta_torch_kind")
    if found != kind.name:
        return Problem(f"is a {found} file, not a {kind.name} file (ta_torch_kind {found!r}); point to the right "
                       "file", False)
    for key, want in (("format_version", version), ("dynamics", ta_torch.sim.DYNAMICS_VERSION)):
        if key not in meta:
            return _lacks(key)
        if meta[key] != want:
            if key == "format_version":
                return _format_problem(meta[key], want)
            return Problem(f"does not match this run: dynamics is {meta[key]} in the file but {want} in the run; "
                           "it was made with other simulator dynamics", True)
    if "checksums" not in meta:
        return _lacks("checksums")
    if header.checksums is None:
        return Problem("is corrupted: its checksums metadata is not a JSON object of tensor digests", False)
    for name in header.tensors:
        if name not in header.checksums:
            return Problem(f"is corrupted: its checksums do not list tensor {name}", False)
    for name in header.checksums:
        if name not in header.tensors:
            return Problem(f"is truncated or corrupted: its checksums list tensor {name}, which it does not hold",
                           False)
    return None


def _lacks(key: str) -> Problem:
    return Problem(f"lacks the metadata key {key!r}; it was not written by ta_torch, or by an older version of it",
                   False)


def _format_problem(found: str, want: str) -> Problem:
    return Problem(f"does not match this run: format_version is {found} in the file but {want} in the run; it was "
                   "written by another version of ta_torch", True)


def read_header(path: Path, kind: Kind) -> Header:
    """The header of a current file of ``kind`` (no tensor is read); raises ``kind.error`` for any other."""
    header = parse_header(path, kind)
    found = problem(header, kind)
    if found is not None:
        raise kind.fail(header.path, found.text)
    return header


class Reader:
    """Reads single tensors of a file whose header ``read_header`` gave, each when it is first asked for: its bytes
    checked against their checksum, then decoded (a compressed tensor) and checked for NaN where asked.

    It holds the file open, so the tensors it reads are the header's even if the file is replaced meanwhile (an
    atomic rewrite makes a new file); it refuses a file that no longer holds the header it was opened for.
    """

    def __init__(self, header: Header, kind: Kind):
        self.header, self.kind = header, kind
        try:
            self._fd = os.open(header.path, os.O_RDONLY)
        except OSError as err:
            raise kind.fail(header.path, f"cannot be read ({err})") from None
        self.bytes_read: dict[str, int] = {}  # per tensor: bytes read from the file (what the tests watch)
        head = self._pread(0, header.data_start)
        if (len(head) != header.data_start
                or hashlib.sha256(head[8:]).hexdigest() != header.digest or os.fstat(self._fd).st_size != header.size):
            self.close()
            raise kind.fail(header.path, "changed while it was being read (did another process rewrite it?)")

    def close(self) -> None:
        if getattr(self, "_fd", None) is not None:
            os.close(self._fd)
            self._fd = None

    def __del__(self):
        self.close()

    def _pread(self, offset: int, length: int, into: memoryview | None = None) -> memoryview:
        buf = memoryview(bytearray(length)) if into is None else into
        done = 0
        while done < length:
            got = os.preadv(self._fd, [buf[done:]], offset + done)
            if got <= 0:
                break
            done += got
        return buf[:done]

    def _count(self, name: str, got: int, wanted: int) -> None:
        self.bytes_read[name] = self.bytes_read.get(name, 0) + got
        if got != wanted:
            raise self.kind.fail(self.header.path, f"is truncated or corrupted: tensor {name} is cut short")

    def _check_digest(self, name: str, digest) -> None:
        """Refuse tensor ``name`` unless ``digest`` (of all its stored bytes) matches its checksum."""
        if digest.hexdigest() != self.header.checksums[name]:
            raise self.kind.fail(self.header.path, f"is corrupted: tensor {name} does not match its checksum (its "
                                                   "bytes changed after it was written)")

    def check(self, expected: dict[str, tuple[tuple[int, ...], torch.dtype]]) -> None:
        """Refuse the file unless it holds tensors of these shapes and dtypes (decoded ones for compressed tensors);
        reads nothing."""
        path = self.header.path
        for name, (shape, dtype) in expected.items():
            want = _describe(DTYPE_CODES[dtype], tuple(shape))
            if name not in self.header.tensors:
                raise self.kind.fail(path, f"does not hold what this run expects: tensor {name} should be {want}, "
                                           "got nothing (the file lacks it)")
            code, got = self.header.stored_as(name)
            if got != tuple(shape) or code != DTYPE_CODES[dtype]:
                raise self.kind.fail(path, f"does not hold what this run expects: tensor {name} should be {want}, "
                                           f"got {_describe(code, got)}")

    def tensor(self, name: str, finite: bool = False, out: torch.Tensor | None = None) -> torch.Tensor:
        """Tensor ``name``, read, checked and decoded now (into ``out``, a tensor of its shape and dtype, if given)."""
        header, path = self.header, self.header.path
        if self._fd is None:
            raise self.kind.fail(path, "was closed before all its tensors were read")
        entry = header.tensors[name]
        length = entry.end - entry.start
        enc = header.encodings.get(name)
        code, shape = header.stored_as(name)
        if out is not None and (tuple(out.shape) != shape or DTYPE_CODES.get(out.dtype) != code
                                or not out.is_contiguous()):
            raise ValueError(f"store.Reader.tensor: out must be a contiguous {_describe(code, shape)} tensor")
        start = header.data_start + entry.start
        digest = hashlib.sha256()
        if enc is None:
            if out is None:
                out = torch.empty(entry.shape, dtype=CODE_DTYPES.get(entry.dtype, torch.uint8))
            view = memoryview(out.view(-1).view(torch.uint8).numpy()) if out.numel() else memoryview(bytearray())
            data = self._pread(start, length, view)
            self._count(name, len(data), length)
            digest.update(data)
            self._check_digest(name, digest)
        else:
            # plane by plane: read, hash and decompress one plane at a time (the stored bytes are checked once all
            # are hashed; a plane that does not decompress is reported as what it is, a damaged file)
            read = [0]  # planes read so far

            def planes():
                at = start
                for size, compressed in enc.planes:
                    data = self._pread(at, size)
                    self._count(name, len(data), size)
                    digest.update(data)
                    at += size
                    read[0] += 1
                    yield data, compressed

            try:
                out = decode_planes(planes(), enc, out)
            except zlib.error as err:
                at = start + sum(size for size, _ in enc.planes[:read[0]])
                for size, _ in enc.planes[read[0]:]:  # hash the rest: a damaged file reads as one
                    digest.update(self._pread(at, size))
                    at += size
                self._check_digest(name, digest)
                raise self.kind.fail(path, f"is corrupted: tensor {name} does not decompress ({err})") from None
            self._check_digest(name, digest)
        if finite and out.is_floating_point() and not bool(torch.isfinite(out).all()):
            raise self.kind.fail(path, f"is unusable: tensor {name} holds NaN or infinite values")
        return out


def read_tensors(header: Header, kind: Kind, expected: dict[str, tuple[tuple[int, ...], torch.dtype]] | None = None,
                 finite: Iterable[str] = (), names: Iterable[str] | None = None) -> dict[str, torch.Tensor]:
    """The tensors of a file whose header ``read_header`` gave, checked (all of them, or ``names``).

    Args:
        expected: name -> (shape, dtype) of tensors the file must hold (checked on the header, before reading).
        finite: names of floating-point tensors that must hold no NaN or infinite value.
        names: the tensors to read (default: every one).
    """
    reader = Reader(header, kind)
    try:
        reader.check(expected or {})
        finite = set(finite)
        return {name: reader.tensor(name, name in finite) for name in sorted(header.tensors if names is None else names)}
    finally:
        reader.close()


def read(path: Path, kind: Kind, expected: dict[str, tuple[tuple[int, ...], torch.dtype]] | None = None,
         finite: Iterable[str] = ()) -> tuple[Header, dict[str, torch.Tensor]]:
    """``read_header`` then ``read_tensors``."""
    header = read_header(path, kind)
    return header, read_tensors(header, kind, expected, finite)
