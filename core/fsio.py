"""File-system helpers: output paths checked up front, atomic writes, and no stale leftovers.

Every file the product writes goes through :func:`atomic_path` (write to a temporary name in the same
folder, then ``os.replace``), so an interrupted run never leaves a half-written output behind.

Temporary names carry the writing process's id (``.STEM.PID-TOKEN.part.SUFFIX``): a run killed with
SIGKILL cannot remove its own, so the next write into the same folder removes every one whose
process is gone (:func:`remove_stale_parts`).
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import os
import re
import secrets
import shutil
import signal
from collections.abc import Iterable, Iterator
from pathlib import Path

from core.errors import InputError

NAME_MAX = 255
"""Longest file name (bytes) of Linux, macOS and Windows file systems."""

_PART = re.compile(r"^\..+\.(?P<pid>\d+)-[0-9a-f]{8}\.part(\.[^/]*)?$")

# Errors that are the machine's state, not a bug: the user can act on them (free space, permissions).
_USER_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM, errno.ENAMETOOLONG,
                errno.EFBIG}


def user_cache_root() -> Path:
    """The user cache of rendered clips (the demo, the evaluation and benchmark clips): ``$PERMO_CACHE``,
    by default ``~/.cache/permo-capture``."""
    return Path(os.environ.get("PERMO_CACHE", Path.home() / ".cache" / "permo-capture"))


def _why(e: OSError) -> str:
    return e.strerror or str(e) or type(e).__name__


def read_input_text(path: str | os.PathLike, missing: str = "no such file") -> str:
    """The UTF-8 text of an input file; a missing one is ``InputError("PATH: <missing>")``, an unreadable
    one ``InputError("PATH: cannot read (why)")``."""
    p = Path(path)
    try:
        return p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"{p}: {missing}") from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"{p}: cannot read ({e})") from None


def probe_writable(folder: str | os.PathLike) -> None:
    """Create and remove a file in ``folder``; InputError saying why that fails.

    ``os.access`` is not enough: it answers yes to root for /proc, /sys and read-only mounts.
    """
    folder = Path(folder)
    name = folder / f".permo-probe.{os.getpid()}-{secrets.token_hex(4)}"
    try:
        fd = os.open(name, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileNotFoundError:
        # The folder exists (checked by the callers) yet a new name in it "does not exist": a virtual
        # file system such as /proc or /sys, where strerror's wording misleads.
        raise InputError(f"cannot write into folder {folder}: its file system does not take new files "
                         "(a virtual file system such as /proc or /sys); choose another folder") from None
    except OSError as e:
        raise InputError(f"cannot write into folder {folder}: {_why(e)}") from None
    try:
        # One byte, so a full disk shows here rather than after the run (creating a name needs no block).
        os.write(fd, b"\0")
    except OSError as e:
        raise InputError(f"cannot write into folder {folder}: {_why(e)}") from None
    finally:
        os.close(fd)
        with contextlib.suppress(OSError):
            os.unlink(name)


def _check_name(p: Path) -> None:
    for part in p.parts:
        if len(os.fsencode(part)) > NAME_MAX:
            raise InputError(f"output path name {part[:40]}... is {len(os.fsencode(part))} bytes "
                             f"long; file systems allow {NAME_MAX}")


def ensure_dir(path: str | os.PathLike) -> Path:
    """Create ``path`` (and parents) or raise InputError saying why it cannot be created or written."""
    p = Path(path)
    _check_name(p)
    if p.exists() and not p.is_dir():
        raise InputError(f"output folder {p} exists and is not a folder; choose another path")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"cannot create output folder {p}: {_why(e)}") from None
    probe_writable(p)
    return p


def _existing_ancestor(p: Path) -> Path:
    probe = p
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    return probe


def check_output_dir(path: str | os.PathLike) -> Path:
    """Validate an output folder before any work starts, creating nothing: it is a folder (or can be
    made inside a writable one) and a file can be written there."""
    p = Path(path)
    _check_name(p)
    if p.exists() and not p.is_dir():
        raise InputError(f"output folder {p} exists and is not a folder; choose another path")
    probe = _existing_ancestor(p)
    if not probe.is_dir():
        raise InputError(f"cannot create output folder {p}: {probe} is not a folder")
    probe_writable(probe)
    return p


def check_output_file(path: str | os.PathLike, overwrite: bool = True) -> Path:
    """Validate an output file path before any work starts (parent creatable and writable, the name
    short enough, no clobbering); nothing is created."""
    p = Path(path)
    _check_name(p)
    if p.exists() and p.is_dir():
        raise InputError(f"output {p} is a folder; give a file name")
    if p.exists() and not overwrite:
        raise InputError(f"output {p} exists; pass --overwrite to replace it")
    parent = p.parent if str(p.parent) else Path(".")
    probe = _existing_ancestor(parent)
    if not probe.is_dir():
        raise InputError(f"cannot create output folder {parent}: {probe} is not a folder")
    try:
        probe_writable(probe)
    except InputError:
        if probe == parent:
            raise
        raise InputError(f"cannot create output folder {parent}: {probe} is not a writable folder") from None
    return p


def check_distinct_outputs(named: dict[str, str | os.PathLike | None]) -> None:
    """InputError when two outputs (option name -> path, None for not given) are the same file."""
    seen: dict[Path, str] = {}
    for opt, path in named.items():
        if not path:
            continue
        key = Path(os.path.abspath(path)).resolve()
        if key in seen:
            raise InputError(f"{seen[key]} and {opt} are the same file ({path}); give each output its own path")
        seen[key] = opt


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError):
        return True
    return True


def remove_stale_parts(folder: str | os.PathLike) -> int:
    """Remove temporary files and folders left in ``folder`` by processes that no longer run (a run
    killed with SIGKILL or by a power cut). Returns how many were removed."""
    removed = 0
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return 0
    for entry in entries:
        m = _PART.match(entry.name)
        if m is None or int(m["pid"]) == os.getpid() or _pid_alive(int(m["pid"])):
            continue
        with contextlib.suppress(OSError):
            if entry.is_dir(follow_symlinks=False):
                shutil.rmtree(entry.path)
            else:
                os.unlink(entry.path)
            removed += 1
    return removed


def part_path(final: str | os.PathLike) -> Path:
    """A fresh temporary name beside ``final`` (nothing is created), within NAME_MAX bytes.

    It keeps the final suffix so libraries that pick a format by suffix (USD, PNG) write the right one;
    a long stem is replaced by its hash so a legal final name never gives an illegal temporary one.
    """
    final = Path(final)
    tag = f"{os.getpid()}-{secrets.token_hex(4)}"
    suffix = final.suffix if len(os.fsencode(final.suffix)) <= 32 else ""
    name = f".{final.stem}.{tag}.part{suffix}"
    if len(os.fsencode(name)) > NAME_MAX:
        name = f".{hashlib.sha1(os.fsencode(final.stem)).hexdigest()[:16]}.{tag}.part{suffix}"
    return final.with_name(name)


def user_os_error(e: OSError, what: str) -> InputError | None:
    """The InputError to raise for an OSError the user can act on (disk full, read-only, no
    permission) while writing ``what``; None for one that is a bug."""
    if e.errno in _USER_ERRNOS:
        return InputError(f"cannot write {what}: {_why(e)}")
    return None


def _disk_full(folder: Path) -> bool:
    try:
        return shutil.disk_usage(folder).free < (1 << 20)
    except OSError:
        return False


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success it replaces ``path``, on error it is removed.

    A full disk or a read-only folder while writing becomes an InputError naming the output.
    """
    final = Path(path)
    folder = final.parent if str(final.parent) else Path(".")
    ensure_dir(folder)
    remove_stale_parts(folder)
    tmp_path = part_path(final)
    try:
        fd = os.open(tmp_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except OSError as e:
        err = user_os_error(e, str(final))
        if err is None:
            raise
        raise err from None
    os.close(fd)
    try:
        yield tmp_path
        # The placeholder is 0600; outputs get the usual permissions (0666 minus the umask).
        umask = os.umask(0)
        os.umask(umask)
        if tmp_path.exists():
            os.chmod(tmp_path, 0o666 & ~umask)
        os.replace(tmp_path, final)
    except BaseException as e:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        if isinstance(e, OSError) and (err := user_os_error(e, str(final))) is not None:
            raise err from None
        if isinstance(e, Exception) and _disk_full(folder):
            # Writers such as USD and torch wrap ENOSPC in their own exception types.
            raise InputError(f"cannot write {final}: no space left on device") from None
        raise


def _missing_dirs(p: Path) -> list[Path]:
    out = []
    p = Path(os.path.abspath(p))
    while not p.exists() and p != p.parent:
        out.append(p)
        p = p.parent
    return out


@contextlib.contextmanager
def undo_on_failure(files: Iterable[str | os.PathLike], folders: Iterable[str | os.PathLike] = ()) -> Iterator[None]:
    """Make a group of outputs all-or-nothing: when the block raises (an error, Ctrl-C, SIGTERM), remove
    each of ``files`` that did not exist before it, every entry of ``folders`` that is new, and the
    folders the block created that are left empty. Files that existed before are kept (whether or not
    the block replaced them: each is whole, being written atomically), so the same command can be run
    again as it was."""
    files = [Path(f) for f in files]
    folders = [Path(d) for d in folders]
    existed = {f for f in files if f.exists()}
    before = {d: (set(os.listdir(d)) if d.is_dir() else set()) for d in folders}
    created = {m for p in [*(f.parent for f in files), *folders] for m in _missing_dirs(p)}
    try:
        yield
    except BaseException:
        # A second Ctrl-C (or SIGTERM) must not cut the cleanup short: hold signals until it is done.
        held = _hold_signals()
        try:
            _undo(files, existed, before, created)
        finally:
            if held is not None:
                signal.pthread_sigmask(signal.SIG_SETMASK, held)
        raise


def _hold_signals():
    if not hasattr(signal, "pthread_sigmask"):
        return None
    return signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})


def _undo(files: list[Path], existed: set[Path], before: dict[Path, set[str]], created: set[Path]) -> None:
    for f in files:
        if f not in existed:
            with contextlib.suppress(OSError):
                f.unlink()
    for d, names in before.items():
        with contextlib.suppress(OSError):
            for entry in os.scandir(d):
                if entry.name not in names:
                    with contextlib.suppress(OSError):
                        if entry.is_dir(follow_symlinks=False):
                            shutil.rmtree(entry.path)
                        else:
                            os.unlink(entry.path)
    for d in sorted(created, key=lambda p: len(p.parts), reverse=True):
        with contextlib.suppress(OSError):
            d.rmdir()  # only when empty


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    return write_bytes_atomic(path, text.encode("utf-8"))


def _identity(path: str | os.PathLike) -> tuple[Path, tuple[int, int] | None]:
    """(resolved path, (device, inode) where the file exists): two names of one file share the second
    even through hard links or bind mounts, where the resolved paths differ."""
    p = Path(os.path.abspath(path)).resolve()
    try:
        st = os.stat(p)
    except OSError:
        return p, None
    return p, (st.st_dev, st.st_ino)


Named = dict[str, str | os.PathLike | None] | Iterable[tuple[str, str | os.PathLike | None]]


def _pairs(named: Named) -> list[tuple[str, str | os.PathLike | None]]:
    return list(named.items()) if isinstance(named, dict) else list(named)


def check_inputs_outputs(inputs: Named, outputs: Named) -> None:
    """Refuse, before any work, an output that is one of the inputs or another output (option name ->
    path, as a dict or (name, path) pairs, so one option may be given several times; None for not given). Files are compared by resolved path and by device and inode, so a
    symlink or hard link to an input counts as the input. Output folders (``--frames-dir``) are
    compared the same way. The messages say which is which: an input given twice, an output onto an
    input (it would be destroyed), or two outputs on one path."""
    seen_in: dict[object, str] = {}
    for opt, path in _pairs(inputs):
        if not path:
            continue
        p, ident = _identity(path)
        for key in (p, ident):
            if key is not None and key in seen_in and seen_in[key] != opt:
                raise InputError(f"{opt} {path} is the same file as {seen_in[key]}; give each its own file")
        seen_in.setdefault(p, opt)
        if ident is not None:
            seen_in.setdefault(ident, opt)
    seen_out: dict[object, str] = {}
    for opt, path in _pairs(outputs):
        if not path:
            continue
        p, ident = _identity(path)
        for key in (p, ident):
            if key is not None and key in seen_in:
                raise InputError(f"{opt} {path} is {seen_in[key]}: an output may not replace an input; "
                                 "choose another path")
            if key is not None and key in seen_out and seen_out[key] == opt:
                raise InputError(f"{opt} {path} is given twice; give each output its own path")
            if key is not None and key in seen_out:
                raise InputError(f"{seen_out[key]} and {opt} are the same file ({path}); give each output "
                                 "its own path")
        seen_out[p] = opt
        if ident is not None:
            seen_out[ident] = opt


LOCK_SUFFIX = ".permo-lock"


def lock_path(output: str | os.PathLike) -> Path:
    """The lock file of an output file or folder: ``.NAME.permo-lock`` beside it."""
    p = Path(os.path.abspath(output))
    return p.with_name(f".{p.name}{LOCK_SUFFIX}")


def _open_locked(lock: Path) -> int | None:
    """An fd holding an exclusive flock on ``lock`` (created if missing), None when another process
    holds it. Re-checked after locking: a run that finished may have unlinked the file meanwhile."""
    import fcntl

    while True:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            return None
        try:
            same = os.stat(lock).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            return fd
        os.close(fd)


def _recover(fd: int, output: Path) -> None:
    """Undo what a killed run (its lock file left behind, its process gone) made of ``output``: the file
    if it was new to that run, or the entries new to it in a folder; and its stale temporary files."""
    import json

    raw = os.pread(fd, 1 << 20, 0)
    try:
        journal = json.loads(raw) if raw else None
    except ValueError:
        journal = None
    if not isinstance(journal, dict) or _pid_alive(int(journal.get("pid", 0)) or os.getpid()):
        return
    if journal.get("before") is None and output.is_dir() and not output.is_symlink():
        # A folder the killed run created: everything in it is that run's (the claim kept others out).
        shutil.rmtree(output, ignore_errors=True)
    elif journal.get("before") is None and output.is_file():
        with contextlib.suppress(OSError):
            output.unlink()
    elif isinstance(journal.get("before"), list) and output.is_dir():
        _undo([], set(), {output: set(journal["before"])}, set())
    remove_stale_parts(output.parent)
    if output.is_dir():
        remove_stale_parts(output)


def _claim_one(output: Path, created: list[Path]) -> int | None:
    """Lock ``output`` (creating its missing parent folders, recorded in ``created``) and write its
    journal; None where its folder cannot be made (the output checks say why, in their words)."""
    import json

    parent = output.parent
    missing = _missing_dirs(parent)
    try:
        probe_writable(_existing_ancestor(parent))
        parent.mkdir(parents=True, exist_ok=True)
    except (InputError, OSError):
        return None
    created.extend(m for m in missing if m not in created)
    try:
        fd = _open_locked(lock_path(output))
    except OSError:
        return None
    if fd is None:
        raise InputError(f"another run is writing {output} now; wait for it to finish or choose another output")
    _recover(fd, output)
    before = sorted(os.listdir(output)) if output.is_dir() else (None if not output.exists() else "file")
    os.ftruncate(fd, 0)
    os.pwrite(fd, json.dumps({"pid": os.getpid(), "before": before}).encode(), 0)
    return fd


@contextlib.contextmanager
def claim_outputs(outputs: Iterable[str | os.PathLike | None]) -> Iterator[None]:
    """Hold every output (files and folders) of one run for its duration, so that two runs on one output
    never mix or delete each other's files: the second is refused with one line. A run killed with
    SIGKILL leaves its lock files; the next run on the same outputs removes what that run had made
    (new files, new folder entries, temporary ``.part`` files) before it starts. The lock files (and
    folders made only for them) are removed when the block ends."""
    paths = sorted({Path(os.path.abspath(o)) for o in outputs if o})
    held: list[tuple[Path, int]] = []
    created: list[Path] = []
    try:
        for p in paths:
            fd = _claim_one(p, created)
            if fd is not None:
                held.append((p, fd))
        yield
    finally:
        for p, fd in held:
            with contextlib.suppress(OSError):
                os.unlink(lock_path(p))
            os.close(fd)
        for d in sorted(created, key=lambda q: len(q.parts), reverse=True):
            with contextlib.suppress(OSError):
                d.rmdir()  # only when empty
