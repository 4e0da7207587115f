"""Lossless compression of tensors: byte planes, each a zlib stream (the codec of ``ta_torch.store``'s compressed
tensors).

A tensor's little-endian bytes are split into byte planes (every element's first byte, then every second byte,
...); each plane is a zlib stream, or raw where zlib would not shrink it, and the planes are joined into one
``uint8`` blob. An ``Encoding`` records the codec, the tensor's dtype and shape, each plane's length and the
checksum of the decoded bytes (its *content* checksum). The dtype codes are safetensors' (``"F32"``).
"""

from __future__ import annotations

import hashlib
import warnings
import zlib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import torch

# safetensors dtype codes of the torch dtypes callers name
DTYPE_CODES = {torch.bool: "BOOL", torch.uint8: "U8", torch.int8: "I8", torch.int16: "I16", torch.float16: "F16",
               torch.bfloat16: "BF16", torch.int32: "I32", torch.float32: "F32", torch.int64: "I64",
               torch.float64: "F64"}
CODE_DTYPES = {code: dtype for dtype, code in DTYPE_CODES.items()}
CODEC = "zlib-planes"
ZLIB_LEVEL = 1  # zlib's fastest level: most of the gain, at some 25 MB/s a thread


@dataclass(frozen=True)
class Encoding:
    """How a compressed tensor is stored (see the module docstring).

    Attributes:
        dtype, shape: the decoded tensor's dtype code (``"F32"``) and shape.
        planes: per byte plane, ``(stored length, compressed)``.
        content: sha256 of the decoded tensor's bytes.
    """

    dtype: str
    shape: tuple[int, ...]
    planes: tuple[tuple[int, bool], ...]
    content: str

    def to_json(self) -> dict:
        return {"codec": CODEC, "dtype": self.dtype, "shape": list(self.shape),
                "planes": [[n, z] for n, z in self.planes], "content": self.content}


def tensor_bytes(t: torch.Tensor) -> memoryview:
    """The tensor's bytes as safetensors stores them (little-endian, C order): a zero-copy view when contiguous."""
    flat = t.detach().cpu().contiguous().reshape(-1)
    return memoryview(flat.view(torch.uint8).numpy())


def content_digest(t: torch.Tensor) -> str:
    """sha256 hex digest of a tensor's bytes (any dtype, bool included)."""
    return hashlib.sha256(tensor_bytes(t)).hexdigest()


def _planes(t: torch.Tensor) -> torch.Tensor:
    """``(B, n)`` uint8: a tensor's little-endian bytes, plane by plane."""
    flat = t.detach().cpu().contiguous().reshape(-1)
    return flat.view(torch.uint8).view(flat.numel(), flat.element_size()).t().contiguous()


def _compress_plane(plane: torch.Tensor) -> tuple[bytes, bool]:
    raw = plane.numpy().tobytes()
    packed = zlib.compress(raw, ZLIB_LEVEL)
    return (packed, True) if len(packed) < len(raw) else (raw, False)


def encode(tensors: dict[str, torch.Tensor], workers: int = 1) -> dict[str, tuple[torch.Tensor, Encoding]]:
    """Compress tensors (see the module docstring): ``{name: (uint8 blob, Encoding)}``. Planes are compressed on
    ``workers`` threads (zlib releases the GIL)."""
    jobs = [(name, p, plane) for name, t in tensors.items() for p, plane in enumerate(_planes(t))]
    if workers > 1 and len(jobs) > 1:
        with ThreadPoolExecutor(max_workers=workers) as pool:
            packed = list(pool.map(lambda job: _compress_plane(job[2]), jobs))
    else:
        packed = [_compress_plane(job[2]) for job in jobs]
    out = {}
    for name, t in tensors.items():
        parts = [pk for (n, _, _), pk in zip(jobs, packed) if n == name]
        blob = b"".join(data for data, _ in parts)
        enc = Encoding(DTYPE_CODES[t.dtype], tuple(t.shape), tuple((len(d), z) for d, z in parts),
                       content_digest(t))
        out[name] = (torch.frombuffer(bytearray(blob), dtype=torch.uint8) if blob else torch.zeros(0, dtype=torch.uint8),
                     enc)
    return out


def decode_planes(planes, enc: Encoding, out: torch.Tensor | None = None) -> torch.Tensor:
    """The tensor of a compressed blob whose planes ``planes`` yields as ``(stored bytes, compressed)``, one at a time,
    decompressed straight into place (into ``out`` if given): at most one plane is held besides the tensor. Raises
    ``zlib.error`` for a plane that does not decompress to its length."""
    if out is None:
        out = torch.empty(enc.shape, dtype=CODE_DTYPES[enc.dtype])
    n = out.numel()
    width = len(enc.planes)
    target = out.view(-1).view(torch.uint8).view(n, width) if n else None
    for p, (data, compressed) in enumerate(planes):
        plane = zlib.decompress(data) if compressed else data
        if len(plane) != n:
            raise zlib.error(f"plane {p} holds {len(plane)} bytes, not {n}")
        if n:
            with warnings.catch_warnings():  # read-only bytes: only read here
                warnings.simplefilter("ignore", UserWarning)
                target[:, p] = torch.frombuffer(plane, dtype=torch.uint8)
        del plane, data
    return out
