"""``permo bench perceive-folder``: the start-up and per-frame cost of ``permo perceive DIR --out-dir OUT``.

Each repeat runs ``permo perceive`` twice in fresh processes: on the folder's N images and on 2N
(each image twice, under a second name). With CPU(N) = S + F and CPU(2N) = S + 2F (F: the CPU of all
N frames once), the start-up is S = 2 CPU(N) - CPU(2N) and the per-frame cost F / N, with no
assumption that one frame costs what another does. Everything a process pays once (interpreter,
imports, model loading, the first forward passes' set-up) is start-up; an untimed run before them
writes the byte code and fills the OS file cache, as any earlier run of a user's would have. CPU time (user + sys of the
child, rusage) is what is reported as the cost: wall time on a shared machine measures the other
processes as well, so it is printed beside the load average it was taken under.
"""

from __future__ import annotations

import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from core.errors import InputError

TARGET_STARTUP_S = 3.0
"""Issue 19: a folder costs at most 3 s of start-up plus the per-frame time."""
DUPLICATE_SUFFIX = "_again"
"""Stem suffix of the second copy of each image in the 2N run."""


@dataclass(frozen=True)
class Run:
    """One ``permo perceive`` process."""

    frames: int
    """Images it was given."""
    cpu_s: float
    """User + system CPU seconds of the process."""
    wall_s: float
    """Wall seconds from start to exit."""
    load_before: float
    """One-minute load average just before it started."""


def startup_and_per_frame(one: Run, two: Run) -> tuple[float, float]:
    """(start-up CPU s, CPU s per frame) from a run on N images and one on the same N images twice."""
    if two.frames != 2 * one.frames:
        raise ValueError(f"the second run must have twice the frames of the first ({one.frames}, {two.frames})")
    frames_cpu = two.cpu_s - one.cpu_s
    return one.cpu_s - frames_cpu, frames_cpu / one.frames


def _images(folder: str, limit: int | None) -> list[Path]:
    from core.frames import IMAGE_SUFFIXES

    d = Path(folder)
    if not d.is_dir():
        raise InputError(f"--images {d} is not a folder")
    files = sorted(f for f in d.iterdir() if f.is_file() and f.suffix.lower() in IMAGE_SUFFIXES)
    if limit is not None:
        if limit < 1:
            raise InputError(f"--frames must be at least 1, got {limit}")
        files = files[:limit]
    if not files:
        raise InputError(f"folder {d} holds no images ({', '.join(IMAGE_SUFFIXES)})")
    return files


def _link(src: Path, dst: Path) -> None:
    # A copy, not a symbolic link: permo perceive does a file given twice (same resolved path) once.
    try:
        os.link(src, dst)
    except OSError:  # another file system
        shutil.copyfile(src, dst)


def _stage(images: list[Path], intrinsics: str | None, root: Path) -> tuple[Path, Path, str | None]:
    """Folders of the N and the 2N run (copies of the images) and the intrinsics argument that fits both."""
    names = {f.stem for f in images}
    clash = sorted(f.name for f in images if f"{f.stem}{DUPLICATE_SUFFIX}" in names)
    if clash:
        raise InputError(f"images {', '.join(clash[:3])} would clash with the second copies "
                         f"(STEM{DUPLICATE_SUFFIX}) of the 2N run; benchmark a folder without them")
    one, two = root / "n", root / "2n"
    one.mkdir()
    two.mkdir()
    for f in images:
        _link(f, one / f.name)
        _link(f, two / f.name)
        _link(f, two / f"{f.stem}{DUPLICATE_SUFFIX}{f.suffix}")
    if intrinsics is None or not Path(intrinsics).is_dir():
        return one, two, intrinsics
    from perceive.folder import intrinsics_for

    calib = root / "calib"
    calib.mkdir()
    for f in images:
        c = intrinsics_for(f, intrinsics)  # InputError now, not in the first child, when one is missing
        _link(c, calib / c.name)
        _link(c, calib / f"{f.stem}{DUPLICATE_SUFFIX}{c.suffix}")
    return one, two, str(calib)


def _perceive(folder: Path, intrinsics: str | None, out: Path, frames: int, warmup: bool = False) -> Run:
    script = Path(sys.executable).parent / "permo"  # what a user runs; the module itself when not installed
    cmd = ([str(script)] if script.is_file() else
           [sys.executable, "-c", "import sys; from permo_cli.main import permo_main; sys.exit(permo_main())"])
    cmd += ["perceive", str(folder), "--out-dir", str(out), "-q"]
    if intrinsics is not None:
        cmd += ["--intrinsics", intrinsics]
    load = os.getloadavg()[0]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    env = dict(os.environ)
    if warmup:
        # Byte code is written as on any ordinary first run, so the timed runs do not compile the
        # project's modules from source when the environment sets PYTHONDONTWRITEBYTECODE.
        env.pop("PYTHONDONTWRITEBYTECODE", None)
    r = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, check=False, env=env)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if r.returncode != 0:
        last = (r.stderr.strip().splitlines() or ["(no message)"])[-1]
        raise InputError(f"permo perceive on {frames} images failed (exit {r.returncode}): {last}")
    written = len(list(out.glob("*.json")))
    if written != frames:
        raise InputError(f"permo perceive wrote {written} results for {frames} images (undecodable images?)")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return Run(frames=frames, cpu_s=cpu, wall_s=wall, load_before=load)


@dataclass(frozen=True)
class PerceiveBenchJob:
    """``permo bench perceive-folder``: the images timed."""

    images: str
    """Folder of images."""
    intrinsics: str | None
    """Calib file, or folder of per-stem calibs."""
    frames: int | None
    """Use the first N images; None: all."""
    repeats: int
    """Pairs of runs (median)."""


def run(job: PerceiveBenchJob) -> dict:
    if job.repeats < 1:
        raise InputError(f"--repeats must be at least 1, got {job.repeats}")
    if job.intrinsics is not None and not Path(job.intrinsics).exists():
        raise InputError(f"--intrinsics {job.intrinsics} does not exist")
    images = _images(job.images, job.frames)
    n = len(images)
    pairs: list[tuple[Run, Run]] = []
    with tempfile.TemporaryDirectory(prefix="permo-bench-perceive-") as tmp:
        root = Path(tmp)
        one, two, intrinsics = _stage(images, job.intrinsics, root)
        # An untimed first run: byte code and the OS file cache (the 69 MB detector graph) as a user's
        # second and later runs find them.
        _perceive(one, intrinsics, root / "warmup", n, warmup=True)
        for r in range(job.repeats):
            # Alternating the order spreads a load change over both kinds of run.
            a, b = ((one, n), (two, 2 * n)) if r % 2 == 0 else ((two, 2 * n), (one, n))
            ra = _perceive(a[0], intrinsics, root / f"out{r}a", a[1])
            rb = _perceive(b[0], intrinsics, root / f"out{r}b", b[1])
            pairs.append((ra, rb) if ra.frames == n else (rb, ra))
    results = [startup_and_per_frame(x, y) for x, y in pairs]
    startups = [s for s, _ in results]
    per_frame = [f for _, f in results]
    # Wall time, the same split: only meaningful on an idle machine.
    wall_startups = [2 * x.wall_s - y.wall_s for x, y in pairs]
    loads = [r.load_before for pair in pairs for r in pair]
    out = {"benchmark": "perceive-folder", "images": str(job.images), "frames": n, "repeats": job.repeats,
           "startup_cpu_s_median": statistics.median(startups), "startup_cpu_s_runs": startups,
           "per_frame_cpu_s_median": statistics.median(per_frame), "per_frame_cpu_s_runs": per_frame,
           "folder_cpu_s_median": statistics.median(x.cpu_s for x, _ in pairs),
           "startup_wall_s_median": statistics.median(wall_startups),
           "folder_wall_s_median": statistics.median(x.wall_s for x, _ in pairs),
           "load_average_1min": {"min": min(loads), "median": statistics.median(loads), "max": max(loads)},
           "cores": os.cpu_count(), "target_startup_s": TARGET_STARTUP_S,
           "runs": [[asdict(x), asdict(y)] for x, y in pairs]}
    return out


def format_text(out: dict, job: PerceiveBenchJob | None = None) -> str:
    n, la, startups = out["frames"], out["load_average_1min"], out["startup_cpu_s_runs"]
    return "\n".join([
        f"permo perceive on {n} images and on {2 * n} (each twice), {out['repeats']} pair(s) of fresh processes",
        (f"start-up: {out['startup_cpu_s_median']:.2f} CPU-s median "
         f"(runs {', '.join(f'{s:.2f}' for s in startups)}; target at most {TARGET_STARTUP_S:.0f} s)"),
        (f"per frame: {out['per_frame_cpu_s_median']:.2f} CPU-s median; the {n}-image folder "
         f"{out['folder_cpu_s_median']:.2f} CPU-s"),
        (f"wall: start-up {out['startup_wall_s_median']:.2f} s, {n}-image folder {out['folder_wall_s_median']:.2f} s "
         f"at load average {la['min']:.1f}-{la['max']:.1f} (median {la['median']:.1f}) on {out['cores']} cores")])
