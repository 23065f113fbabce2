"""File-system helpers: output folders that fail with a clear message and atomic writes.

Every file the product writes goes through :func:`atomic_path` (write to a temporary name in the same
folder, then ``os.replace``), so an interrupted run never leaves a half-written output behind.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

from perceive.errors import InputError


def ensure_dir(path: str | os.PathLike) -> Path:
    """Create ``path`` (and parents) or raise InputError saying why it cannot be created."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise InputError(f"output folder {p} exists and is not a folder; choose another path")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"cannot create output folder {p}: {e.strerror or e}") from None
    if not os.access(p, os.W_OK):
        raise InputError(f"output folder {p} is not writable")
    return p


def check_output_file(path: str | os.PathLike, overwrite: bool = True) -> Path:
    """Validate an output file path before any work starts (parent creatable, no clobbering)."""
    p = Path(path)
    if p.exists() and p.is_dir():
        raise InputError(f"output {p} is a folder; give a file name")
    if p.exists() and not overwrite:
        raise InputError(f"output {p} exists; pass --overwrite to replace it")
    parent = p.parent if str(p.parent) else Path(".")
    probe = parent
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir() or not os.access(probe, os.W_OK):
        raise InputError(f"cannot create output folder {parent}: {probe} is not a writable folder")
    return p


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success it replaces ``path``, on error it is removed.

    The temporary file keeps the final suffix so libraries that pick a format by suffix (USD, PNG)
    write the right one.
    """
    final = Path(path)
    ensure_dir(final.parent if str(final.parent) else ".")
    fd, tmp = tempfile.mkstemp(prefix=f".{final.stem}.", suffix=f".part{final.suffix}", dir=final.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        # mkstemp creates 0600 files; outputs get the usual permissions (0666 minus the umask).
        umask = os.umask(0)
        os.umask(umask)
        if tmp_path.exists():
            os.chmod(tmp_path, 0o666 & ~umask)
        os.replace(tmp_path, final)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        raise


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    return write_bytes_atomic(path, text.encode("utf-8"))
