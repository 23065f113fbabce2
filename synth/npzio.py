"""Byte-reproducible ``.npz`` writing (numpy's own stamps the current time into the zip entries).

Dense label maps are mostly NaN (UV off the vehicles) with noisy floats elsewhere. zlib spends most
of its time on the noisy part and gains almost nothing there, so for arrays named in ``nan_runs``
the deflate stream is written directly: long runs of the canonical float32 NaN become fixed-Huffman
blocks of distance-4 matches (a few bits per 258 bytes), everything else goes into stored blocks.
The result is an ordinary deflate entry that every zip reader (``np.load``) decodes.
"""

from __future__ import annotations

import io
import struct
import zipfile
import zlib
from pathlib import Path

import numpy as np

from core.fsio import atomic_path

_NAN32 = 0x7FC00000
"""Bit pattern of ``np.float32(np.nan)`` (the NaN numpy writes); other NaN payloads stay stored."""
_MIN_RUN_WORDS = 64
"""NaN runs shorter than this (in float32 words) are cheaper to store than to encode."""


def _rev(code: int, n: int) -> int:
    """Huffman codes are sent most significant bit first into an LSB-first bit stream."""
    return int(f"{code:0{n}b}"[::-1], 2)


def _fixed_lit(sym: int) -> tuple[int, int]:
    """(bit-reversed code, length) of a literal/length symbol in the fixed Huffman code (RFC 1951 3.2.6)."""
    if sym < 144:
        c, n = 0x30 + sym, 8
    elif sym < 256:
        c, n = 0x190 + sym - 144, 9
    elif sym < 280:
        c, n = sym - 256, 7
    else:
        c, n = 0xC0 + sym - 280, 8
    return _rev(c, n), n


_LEN_BASE = (3, 4, 5, 6, 7, 8, 9, 10, 11, 13, 15, 17, 19, 23, 27, 31, 35, 43, 51, 59, 67, 83, 99, 115, 131, 163,
             195, 227, 258)
_LEN_EXTRA = (0,) * 8 + (1,) * 4 + (2,) * 4 + (3,) * 4 + (4,) * 4 + (5,) * 4 + (0,)
_DIST4 = (_rev(3, 5), 5)  # distance 4 is distance code 3, no extra bits


def _match_bits(length: int) -> tuple[int, int]:
    """(bits, count) of one <length, distance 4> match, 3 <= length <= 258."""
    i = max(k for k in range(len(_LEN_BASE)) if _LEN_BASE[k] <= length)
    c, n = _fixed_lit(257 + i)
    e = _LEN_EXTRA[i]
    bits = c | ((length - _LEN_BASE[i]) << n) | (_DIST4[0] << (n + e))
    return bits, n + e + _DIST4[1]


_M258 = _match_bits(258)


class _Deflate:
    """Minimal raw-deflate writer: stored blocks and fixed-Huffman blocks of periodic 4-byte runs."""

    def __init__(self):
        self.out: list[bytes] = []
        self.acc = 0
        self.nbits = 0

    def bits(self, value: int, n: int) -> None:
        self.acc |= value << self.nbits
        self.nbits += n

    def _align(self) -> None:
        nbytes = (self.nbits + 7) // 8
        if nbytes:
            self.out.append(self.acc.to_bytes(nbytes, "little"))
        self.acc = self.nbits = 0

    def stored(self, data: memoryview) -> None:
        for a in range(0, len(data), 65535):
            chunk = data[a:a + 65535]
            self.bits(0, 3)  # BFINAL 0, BTYPE 00
            self._align()
            self.out.append(struct.pack("<HH", len(chunk), 0xFFFF ^ len(chunk)))
            self.out.append(bytes(chunk))

    def periodic(self, pattern: bytes, n: int) -> None:
        """``n`` bytes (n >= 4) repeating the 4-byte ``pattern``, in one fixed-Huffman block."""
        self.bits(0b010, 3)  # BFINAL 0, BTYPE 01 (fixed Huffman)
        for b in pattern:
            self.bits(*_fixed_lit(b))
        rem = n - 4
        k, r = divmod(rem, 258)
        if 0 < r < 3 and k:  # a match is at least 3 long: borrow from one full match
            k -= 1
            r += 258
        if k:
            t, tn = _M258
            self.bits(t * (((1 << (tn * k)) - 1) // ((1 << tn) - 1)), tn * k)
        if r > 258:
            self.bits(*_match_bits(r - 129))
            r = 129
        if r >= 3:
            self.bits(*_match_bits(r))
        else:
            for i in range(r):
                self.bits(*_fixed_lit(pattern[(n - r + i) % 4]))
        self.bits(0, 7)  # end of block

    def finish(self) -> bytes:
        self.bits(0b011, 3)  # BFINAL 1, fixed Huffman, immediately ended
        self.bits(0, 7)
        self._align()
        return b"".join(self.out)


def deflate_nan_runs(data: bytes, offset: int) -> bytes:
    """Raw deflate of ``data`` whose float32 words start at byte ``offset`` (the .npy header before)."""
    words = np.frombuffer(data, np.uint32, offset=offset, count=(len(data) - offset) // 4)
    is_nan = np.zeros(len(words) + 2, np.int8)
    is_nan[1:-1] = words == _NAN32
    edges = np.flatnonzero(np.diff(is_nan))
    starts, ends = edges[0::2], edges[1::2]
    long = ends - starts >= _MIN_RUN_WORDS
    mv = memoryview(data)
    d = _Deflate()
    pos = 0
    pattern = struct.pack("<I", _NAN32)
    for s, e in zip(starts[long].tolist(), ends[long].tolist()):
        a, b = offset + 4 * s, offset + 4 * e
        if a > pos:
            d.stored(mv[pos:a])
        d.periodic(pattern, b - a)
        pos = b
    if pos < len(data):
        d.stored(mv[pos:])
    return d.finish()


def _npy(a: np.ndarray) -> tuple[bytes, int]:
    b = io.BytesIO()
    np.lib.format.write_array(b, np.ascontiguousarray(a), allow_pickle=False)
    raw = b.getvalue()
    return raw, len(raw) - a.nbytes


_DOS_DATE = (1 << 5) | 1  # 1980-01-01 (time 00:00:00)


def npz_bytes(arrays: dict[str, np.ndarray], level: int = 1, stored: tuple[str, ...] = (),
              nan_runs: tuple[str, ...] = ()) -> bytes:
    """Zip of ``.npy`` entries with fixed timestamps; names in ``stored`` are not compressed (float
    maps with noisy mantissas hardly compress and cost more time than they save); float32 arrays named
    in ``nan_runs`` have only their NaN runs compressed (see the module docstring)."""
    out = io.BytesIO()
    central = []
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        raw, off = _npy(a)
        if name in stored:
            method, payload = zipfile.ZIP_STORED, raw
        elif name in nan_runs and a.dtype == np.float32:
            method, payload = zipfile.ZIP_DEFLATED, deflate_nan_runs(raw, off)
        else:
            c = zlib.compressobj(level, zlib.DEFLATED, -15)
            method, payload = zipfile.ZIP_DEFLATED, c.compress(raw) + c.flush()
        fname = (name + ".npy").encode()
        crc = zlib.crc32(raw)
        head_at = out.tell()
        out.write(struct.pack("<IHHHHHIIIHH", 0x04034B50, 20, 0, method, 0, _DOS_DATE, crc, len(payload), len(raw),
                              len(fname), 0))
        out.write(fname)
        out.write(payload)
        central.append(struct.pack("<IHHHHHHIIIHHHHHII", 0x02014B50, 0x0314, 20, 0, method, 0, _DOS_DATE, crc,
                                   len(payload), len(raw), len(fname), 0, 0, 0, 0, 0o644 << 16, head_at) + fname)
    cd_at = out.tell()
    for c in central:
        out.write(c)
    out.write(struct.pack("<IHHHHIIH", 0x06054B50, 0, 0, len(central), len(central), out.tell() - cd_at, cd_at, 0))
    return out.getvalue()


def write_npz(path: str | Path, arrays: dict[str, np.ndarray], stored: tuple[str, ...] = (),
              nan_runs: tuple[str, ...] = ()) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_bytes(npz_bytes(arrays, stored=stored, nan_runs=nan_runs))
    return Path(path)
