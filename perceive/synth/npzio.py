"""Byte-reproducible ``.npz`` writing (numpy's own stamps the current time into the zip entries)."""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

import numpy as np

from perceive.fsio import atomic_path


def npz_bytes(arrays: dict[str, np.ndarray], level: int = 1, stored: tuple[str, ...] = ()) -> bytes:
    """Zip of ``.npy`` entries with fixed timestamps; names in ``stored`` are not compressed (float
    maps with noisy mantissas hardly compress and cost more time than they save)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=level) as zf:
        for name in sorted(arrays):
            info = zipfile.ZipInfo(name + ".npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_STORED if name in stored else zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            b = io.BytesIO()
            np.lib.format.write_array(b, np.ascontiguousarray(arrays[name]), allow_pickle=False)
            zf.writestr(info, b.getvalue(), compresslevel=level)
    return buf.getvalue()


def write_npz(path: str | Path, arrays: dict[str, np.ndarray], stored: tuple[str, ...] = ()) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_bytes(npz_bytes(arrays, stored=stored))
    return Path(path)
