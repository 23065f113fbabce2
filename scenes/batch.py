"""``permo batch``: many videos as one job, each captured exactly as ``permo-capture`` captures it.

Every video runs :func:`scenes.capture_run.run` (the ``permo-capture`` code path, options and outputs)
into ``DIR/NAME/``. On Ray (the optional ``batch`` extra) each worker is an actor that loads the model
once and captures one video per task; without Ray, or with one local worker, the same worker object
runs the same loop in this process. Videos are independent, so Ray only has to place them: no
scheduling of our own beyond handing the next video to an idle worker.

Safety and resuming: a video is captured into a hidden staging folder ``DIR/.NAME.partial/`` that is
renamed to ``DIR/NAME/`` only once every output is written, so ``DIR/NAME/`` is always complete. It is
complete when its capture file (``scene.permo.json``, written after the scene files) is there; a
rerun skips such videos. An interrupted or killed run leaves only staging folders, which the next run
(or the interrupted driver itself) removes.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import shlex
import shutil
import time
from collections import deque
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from core.errors import InputError
from core.frames import IMAGE_SUFFIXES
from core.fsio import check_output_dir, ensure_dir, write_text_atomic
from core.log import get_logger, progress
from scenes.capture_run import CaptureJob

log = get_logger(__name__)

VIDEO_SUFFIXES = (".mp4", ".avi", ".mkv", ".mov", ".m4v", ".webm")
LIST_SUFFIXES = (".txt", ".list")
REPORT_NAME = "batch_report.json"
REPORT_FORMAT = "permo-batch/1"
CAPTURE_REPORT = "report.json"


@dataclass(frozen=True)
class BatchVideo:
    path: Path
    """The input, absolute: a video file, a folder of frames or one image."""
    name: str
    """Its output folder under the batch's output folder: the file (or folder) name without suffix, with
    8 hex digits of the path's hash appended where two inputs share a name (stable across reruns)."""
    intrinsics: str | None = None
    """This video's intrinsics file (absolute) from a list file; None: the batch's own intrinsics or field of view."""


@dataclass(frozen=True)
class BatchJob:
    """What every video of a batch shares."""

    out_dir: Path
    """Absolute; each video's outputs go to ``out_dir / name``."""
    scenes: tuple[str, ...]
    """Scene file names written in each video's folder (``scene.usd``, ...), in order."""
    capture: CaptureJob = field(default_factory=lambda: CaptureJob(outs=()))
    """Every video's capture as ``permo-capture`` would run it, less the video, its outputs and its
    intrinsics (:func:`video_job` fills them): configuration (a torch device 'auto' is decided by each
    worker), preset names, file paths absolute (Ray workers run in folders of their own)."""
    verbose: int = 0


@dataclass(frozen=True)
class VideoOutcome:
    """One row of the batch report."""

    video: str
    name: str
    status: str
    """'done', 'skipped' (already complete) or 'failed'."""
    frames: int | None = None
    tracks: int | None = None
    coverage: float | None = None
    """The capture report's coverage figure where it has one (issue 15), else None."""
    time_s: float = 0.0
    """Wall time of the last attempt (seconds); a skipped video keeps the time of the run that captured
    it (from the earlier batch report; 0 where there is none)."""
    attempts: int = 0
    reason: str | None = None
    """Failed: one line saying why (the last attempt's error)."""
    retryable: bool = False
    """Failed for a reason that may pass on another try (not bad input); not written to the report."""

    def row(self) -> dict:
        d = asdict(self)
        d.pop("retryable")
        return d


# ----------------------------------------------------------------------------------------- inputs

def _read_list(path: Path) -> list[tuple[Path, str | None]]:
    """A list file: one ``VIDEO [INTRINSICS]`` per line (shell quoting for spaces, ``#`` comments);
    relative paths are relative to the list file's folder."""
    out = []
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"list file {path} cannot be read: {e}") from None
    for no, line in enumerate(lines, 1):
        try:
            fields = shlex.split(line, comments=True)
        except ValueError as e:
            raise InputError(f"{path}:{no}: {e}") from None
        if not fields:
            continue
        if len(fields) > 2:
            raise InputError(f"{path}:{no}: expected 'VIDEO [INTRINSICS]', got {len(fields)} fields")
        video = (path.parent / fields[0]).absolute()
        intr = str((path.parent / fields[1]).absolute()) if len(fields) == 2 else None
        if not video.exists():
            raise InputError(f"{path}:{no}: {video} does not exist")
        if intr is not None and not Path(intr).is_file():
            raise InputError(f"{path}:{no}: intrinsics file {intr} does not exist")
        out.append((video, intr))
    if not out:
        raise InputError(f"list file {path} names no video")
    return out


def _expand(arg: str) -> list[tuple[Path, str | None]]:
    p = Path(arg).absolute()
    if not p.exists():
        raise InputError(f"input {arg} does not exist")
    if p.is_dir():
        videos = sorted(f for f in p.rglob("*") if f.suffix.lower() in VIDEO_SUFFIXES and f.is_file())
        if videos:
            return [(v, None) for v in videos]
        if any(f.suffix.lower() in IMAGE_SUFFIXES for f in p.iterdir()):
            return [(p, None)]  # a folder of frames is one video, as for permo-capture
        raise InputError(f"folder {arg} holds no videos ({', '.join(VIDEO_SUFFIXES)}) and no frames")
    if p.suffix.lower() in LIST_SUFFIXES:
        return _read_list(p)
    return [(p, None)]


def collect_videos(inputs: list[str]) -> list[BatchVideo]:
    """The batch's videos in input order (an input named twice once), each with its output name."""
    found: dict[Path, str | None] = {}
    for arg in inputs:
        for video, intr in _expand(arg):
            key = video.resolve()
            if key in found and found[key] != intr:
                raise InputError(f"{video} is listed twice with different intrinsics")
            found[key] = intr
    if not found:
        raise InputError("no input videos given")
    stems: dict[str, int] = {}
    for v in found:
        stems[_stem(v)] = stems.get(_stem(v), 0) + 1
    out = []
    for v, intr in found.items():
        name = _stem(v)
        if stems[name] > 1:
            name += "-" + hashlib.sha1(str(v).encode()).hexdigest()[:8]
        out.append(BatchVideo(v, name, intr))
    return out


def _stem(p: Path) -> str:
    return p.name if p.is_dir() else p.stem


# ----------------------------------------------------------------------------------------- outputs

def video_dir(job: BatchJob, v: BatchVideo) -> Path:
    return job.out_dir / v.name


def staging_dir(job: BatchJob, v: BatchVideo) -> Path:
    return job.out_dir / f".{v.name}.partial"


def _old_dir(job: BatchJob, v: BatchVideo) -> Path:
    return job.out_dir / f".{v.name}.old"


def complete_marker(job: BatchJob, v: BatchVideo) -> Path:
    """The file whose presence says the video's outputs are complete: its capture file, which
    permo-capture writes after the scene files."""
    from scenes.export import capture_file_path

    return capture_file_path(video_dir(job, v) / job.scenes[0])


def is_complete(job: BatchJob, v: BatchVideo) -> bool:
    return complete_marker(job, v).is_file()


def remove_staging(job: BatchJob, v: BatchVideo) -> None:
    for d in (staging_dir(job, v), _old_dir(job, v)):
        shutil.rmtree(d, ignore_errors=True)


def _publish(job: BatchJob, v: BatchVideo) -> None:
    """Rename the finished staging folder to DIR/NAME (replacing an earlier, incomplete one)."""
    final, old = video_dir(job, v), _old_dir(job, v)
    if final.exists():
        shutil.rmtree(old, ignore_errors=True)
        os.replace(final, old)
    os.replace(staging_dir(job, v), final)
    shutil.rmtree(old, ignore_errors=True)


def _final_paths_in_report(stage: Path, final: Path) -> None:
    """The run report records its arguments: name the outputs where they end up, not where they
    were staged (the scene files hold only paths relative to their folder)."""
    rep = stage / CAPTURE_REPORT
    if rep.is_file():
        text = rep.read_text()
        write_text_atomic(rep, text.replace(json.dumps(str(stage))[1:-1], json.dumps(str(final))[1:-1]))


def _earlier_rows(path: Path) -> dict[str, dict]:
    """Per video name, the capture time and attempts an earlier batch report gives it (so a rerun that
    skips a complete video does not report it as taking no time); {} where there is no readable report."""
    from core.validate import check_number

    try:
        rows = json.loads(path.read_text()).get("videos", [])
        out = {}
        for r in rows:
            if r.get("status") in ("done", "skipped") and isinstance(r.get("name"), str):
                out[r["name"]] = {"time_s": check_number(r.get("time_s", 0.0), "time_s", 0.0, 1e7),
                                  "attempts": int(check_number(r.get("attempts", 0), "attempts", 0, 1e3, integer=True))}
        return out
    except (OSError, ValueError, AttributeError, TypeError, InputError):
        return {}


def _report_figures(folder: Path) -> dict:
    """Frames, tracks and coverage from a finished video's capture report."""
    try:
        rep = json.loads((folder / CAPTURE_REPORT).read_text())
    except (OSError, json.JSONDecodeError):
        return {}
    quality = rep.get("quality") if isinstance(rep.get("quality"), dict) else {}
    cov = rep.get("coverage", quality.get("coverage"))
    return {"frames": rep.get("frames"), "tracks": len(rep.get("tracks", [])),
            "coverage": float(cov) if isinstance(cov, (int, float)) else None}


def video_job(job: BatchJob, v: BatchVideo, folder: Path) -> CaptureJob:
    """The capture job of one video, writing into ``folder``: the batch's capture with the video, its
    outputs and report, and its own intrinsics file where the list names one."""
    outs = tuple(str(folder / s) for s in job.scenes)
    report = str(folder / CAPTURE_REPORT)
    intrinsics, fov = ((v.intrinsics, None) if v.intrinsics is not None
                       else (job.capture.intrinsics, job.capture.fov))
    # The report's record of the run's arguments names this video's input and outputs.
    record = {**job.capture.arguments, "video": str(v.path), "out": list(outs), "report": report,
              "intrinsics": intrinsics, "fov": fov}
    return replace(job.capture, video=str(v.path), demo=False, outs=outs, report=report, intrinsics=intrinsics,
                   fov=fov, arguments=record)


# ----------------------------------------------------------------------------------------- worker

def _one_line(e: BaseException) -> str:
    msg = " ".join(str(e).split())
    msg = msg if isinstance(e, InputError) else f"{type(e).__name__}: {msg}".rstrip(": ")
    return msg[:300]


class CaptureWorker:
    """Captures videos one after another, keeping the loaded model between them. A Ray actor in a
    batch on Ray (one per worker process), a plain object in-process."""

    def __init__(self, verbose: int = 0, own_process: bool = False):
        if own_process:
            from core.log import quiet_library_warnings, setup_logging

            # A Ray worker's output goes to the driver's terminal: warnings, no progress bars.
            setup_logging(verbose, quiet=verbose <= 0)
            quiet_library_warnings(verbose)
        self._perceivers: dict[str, object] = {}

    def _perceiver(self, pcfg, labels):
        from perceive.pipeline import Perceiver

        key = repr((pcfg, labels))
        if key not in self._perceivers:
            self._perceivers[key] = Perceiver(pcfg, labels=labels)
        return self._perceivers[key]

    def loaded_models(self) -> int:
        """How many models this worker holds (one per distinct perception configuration)."""
        return len(self._perceivers)

    def capture(self, job: BatchJob, v: BatchVideo, attempt: int = 1) -> VideoOutcome:
        from scenes.capture_run import run as capture

        t0 = time.perf_counter()
        remove_staging(job, v)
        stage = ensure_dir(staging_dir(job, v))
        try:
            capture(video_job(job, v, stage), load_perceiver=self._perceiver)
            _final_paths_in_report(stage, video_dir(job, v))
            _publish(job, v)
        except Exception as e:  # noqa: BLE001 - one video's failure, whatever it is, must not end the batch
            return VideoOutcome(str(v.path), v.name, "failed", time_s=time.perf_counter() - t0, attempts=attempt,
                                reason=_one_line(e), retryable=not isinstance(e, InputError))
        finally:
            remove_staging(job, v)  # after _publish there is nothing left to remove
        return VideoOutcome(str(v.path), v.name, "done", time_s=time.perf_counter() - t0, attempts=attempt,
                            **_report_figures(video_dir(job, v)))


# ----------------------------------------------------------------------------------------- runners

@contextlib.contextmanager
def _captures_quiet(verbose: int):
    """In-process, each capture's info lines (which name the staging folder) are held back unless -v;
    the batch's own lines, warnings and the frames bar stay."""
    import logging

    root, own = logging.getLogger("permo"), logging.getLogger(log.name)
    before = (root.level, own.level)
    if verbose <= 0 and root.level <= logging.INFO:
        own.setLevel(root.level)
        root.setLevel(logging.WARNING)
    try:
        yield
    finally:
        root.setLevel(before[0])
        own.setLevel(before[1])


def _in_process(job: BatchJob, videos: list[BatchVideo], retries: int) -> Iterator[VideoOutcome]:
    worker = CaptureWorker(job.verbose)
    for v in videos:
        for attempt in range(1, retries + 2):
            with _captures_quiet(job.verbose):
                out = worker.capture(job, v, attempt)
            if out.status == "done" or not out.retryable or attempt > retries:
                break
            log.warning("%s failed (%s); trying again (%d of %d)", v.name, out.reason, attempt, retries)
        yield out


def _on_ray(job: BatchJob, videos: list[BatchVideo], retries: int, workers: int, cpus: float,
            gpus: float) -> Iterator[VideoOutcome]:
    """Hand each video to the next idle actor; retry failures; yield outcomes as they finish."""
    import ray
    from ray.exceptions import RayActorError, RayTaskError

    remote = ray.remote(CaptureWorker).options(num_cpus=cpus, num_gpus=gpus, max_restarts=0)

    def new_actor():
        return remote.remote(job.verbose, True)

    actors = [new_actor() for _ in range(workers)]
    idle = list(range(workers))
    todo = deque((v, 1) for v in videos)
    running: dict = {}  # ObjectRef -> (actor index, video, attempt)
    try:
        while todo or running:
            while idle and todo:
                i = idle.pop()
                v, attempt = todo.popleft()
                running[actors[i].capture.remote(job, v, attempt)] = (i, v, attempt)
            ready, _ = ray.wait(list(running), num_returns=1)
            for ref in ready:
                i, v, attempt = running.pop(ref)
                try:
                    out = ray.get(ref)
                except RayActorError as e:  # the worker process died (out of memory, a crash)
                    remove_staging(job, v)  # it cannot clean up after itself
                    actors[i] = new_actor()
                    out = VideoOutcome(str(v.path), v.name, "failed", attempts=attempt, reason=_one_line(e),
                                       retryable=True)
                except RayTaskError as e:
                    out = VideoOutcome(str(v.path), v.name, "failed", attempts=attempt,
                                       reason=_one_line(e.cause if e.cause is not None else e), retryable=True)
                idle.append(i)
                if out.status == "failed" and out.retryable and attempt <= retries:
                    log.warning("%s failed (%s); trying again (%d of %d)", v.name, out.reason, attempt, retries)
                    todo.append((v, attempt + 1))
                    continue
                yield out
    except BaseException:
        # Ctrl-C (or an error here): stop every worker, wait until they are gone, then remove what
        # they were writing, so no half-written output survives the driver.
        for a in actors:
            with contextlib.suppress(Exception):  # a terminal's Ctrl-C may have stopped Ray itself already
                ray.kill(a, no_restart=True)
        if running:
            with contextlib.suppress(Exception):
                ray.wait(list(running), num_returns=len(running), timeout=30)
        for _, v, _ in running.values():
            remove_staging(job, v)
        raise


def _ray_available() -> bool:
    import importlib.util

    return importlib.util.find_spec("ray") is not None


UNIX_PATH_MAX = 107
"""Longest AF_UNIX socket path (bytes) on Linux; Ray puts its sockets under its temporary folder."""
RAY_SOCKET_TAIL = len("/ray/session_2026-12-25_03-07-34_326558_4194304/sockets/plasma_store")
"""The part of Ray's longest socket path below its temporary root."""


def ray_temp_root() -> str | None:
    """A temporary root for a local Ray whose socket paths fit :data:`UNIX_PATH_MAX`: None (Ray's own
    choice, under $TMPDIR) where that is short enough, else the first writable folder of those Python's
    ``tempfile`` falls back to; a deep $TMPDIR would otherwise stop Ray with an OSError."""
    import tempfile

    if len(os.fsencode(tempfile.gettempdir())) + RAY_SOCKET_TAIL <= UNIX_PATH_MAX:
        return None
    for d in tempfile._candidate_tempdir_list():  # the system's folders after the environment's
        if len(os.fsencode(d)) + RAY_SOCKET_TAIL <= UNIX_PATH_MAX and os.path.isdir(d) and os.access(d, os.W_OK):
            return d
    raise InputError(f"the temporary folder {tempfile.gettempdir()} is too deep for Ray's socket paths "
                     f"({UNIX_PATH_MAX} bytes); set TMPDIR to a shorter folder")


@contextlib.contextmanager
def _ray_session(address: str):
    import logging

    if address == "local":
        # Ray runs its workers 15 nice levels below the node by default (background work): on a busy
        # machine they then starve. Here they are the job: the captures run at the driver's priority,
        # as permo-capture would (measured: at load 16 on 2 cores, nice 19 workers got 2% CPU each).
        os.environ.setdefault("RAY_worker_niceness", "0")
    # Ray's C++ parts (raylet, object store) print their warnings as glog lines on the driver's
    # stdout, among the batch's own table; errors still come through.
    os.environ.setdefault("RAY_BACKEND_LOG_LEVEL", "error")
    import ray

    root = ray_temp_root() if address == "local" else None
    extra = {"_temp_dir": os.path.join(root, "ray")} if root else {}
    try:
        ray.init(address=address, include_dashboard=False, logging_level=logging.WARNING,
                 configure_logging=True, log_to_driver=True, **extra)
    except (ConnectionError, RuntimeError, ValueError) as e:
        raise InputError(f"Ray at {address}: cannot start or reach it: {' '.join(str(e).split())}") from None
    try:
        yield ray
    finally:
        ray.shutdown()


@contextlib.contextmanager
def _lock(out_dir: Path):
    """One batch per output folder at a time (two would capture the same videos into one place)."""
    fd = os.open(out_dir, os.O_RDONLY)  # the folder itself is locked: no lock file to leave behind
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise InputError(f"another permo batch is writing into {out_dir}") from None
        yield
    finally:
        os.close(fd)


def run_batch(videos: list[BatchVideo], job: BatchJob, *, workers: int | None = None, address: str = "local",
              retries: int = 1, cpus_per_task: float = 1.0, gpus_per_task: float = 0.0,
              overwrite: bool = False) -> dict:
    """Capture every video not yet complete; returns the batch report (also written to
    ``out_dir/batch_report.json``). ``workers`` None: one per CPU Ray offers (capped by the videos)."""
    if retries < 0:
        raise InputError(f"retries must be 0 or more, got {retries}")
    if workers is not None and workers < 1:
        raise InputError(f"workers must be at least 1, got {workers}")
    if not cpus_per_task > 0 or gpus_per_task < 0:
        raise InputError("cpus_per_task must be positive and gpus_per_task 0 or more")
    have_ray = _ray_available()
    if address != "local" and not have_ray:
        raise InputError(f"the Ray address {address} needs Ray: pip install -e '.[batch]'")
    check_output_dir(job.out_dir)
    ensure_dir(job.out_dir)
    t0 = time.perf_counter()
    with _lock(job.out_dir):
        for v in videos:
            remove_staging(job, v)  # left by a killed run
        rows: dict[str, VideoOutcome] = {}
        todo = []
        earlier = _earlier_rows(job.out_dir / REPORT_NAME)
        for v in videos:
            if is_complete(job, v) and not overwrite:
                rows[v.name] = VideoOutcome(str(v.path), v.name, "skipped", **_report_figures(video_dir(job, v)),
                                            **earlier.get(v.name, {}))
            else:
                todo.append(v)
        in_process = not todo or not have_ray or (workers == 1 and address == "local")
        if not have_ray and (workers or 0) > 1:
            log.warning("Ray is not installed (pip install -e '.[batch]'): capturing the videos one after "
                        "another in this process")
        mode = "in-process" if in_process else "ray"
        stream = (contextlib.nullcontext((1, _in_process(job, todo, retries))) if in_process else
                  _ray_outcomes(job, todo, retries, workers, address, cpus_per_task, gpus_per_task))
        with stream as (n, outcomes):
            log.info("%d videos: %d to capture (%s, %d worker%s), %d already complete", len(videos), len(todo),
                     mode, n, "s" if n > 1 else "", len(videos) - len(todo))
            for out in progress(outcomes, total=len(todo), desc="videos", unit="video"):
                rows[out.name] = out
                if out.status == "done":
                    log.info("%s: %s frames, %s tracks, %.1f s", out.name, out.frames, out.tracks, out.time_s)
                else:
                    log.warning("%s failed after %d attempt%s: %s", out.name, out.attempts,
                                "s" if out.attempts > 1 else "", out.reason)
        ordered = [rows[v.name] for v in videos]
        counts = {s: sum(r.status == s for r in ordered) for s in ("done", "skipped", "failed")}
        report = {"format": REPORT_FORMAT, "out_dir": str(job.out_dir), "mode": mode, "address": address,
                  "workers": n, "retries": retries, "wall_s": round(time.perf_counter() - t0, 3),
                  "counts": counts, "videos": [r.row() for r in ordered]}
        write_text_atomic(job.out_dir / REPORT_NAME, json.dumps(report, indent=2) + "\n")
    return report


def _ray_workers(ray, videos: int, workers: int | None, cpus: float, gpus: float) -> int:
    res = ray.cluster_resources()
    fit = int(res.get("CPU", 1) // cpus)
    if gpus > 0:
        if res.get("GPU", 0) < gpus:
            raise InputError(f"{gpus:g} GPUs per task: the Ray cluster has {res.get('GPU', 0):g} GPUs")
        fit = min(fit, int(res["GPU"] // gpus))
    return max(1, min(videos, workers if workers is not None else max(1, fit)))


@contextlib.contextmanager
def _ray_outcomes(job, todo, retries, workers, address, cpus, gpus):
    """(number of workers, outcomes as they finish) of a batch on Ray, within one Ray session."""
    with _ray_session(address) as ray:
        n = _ray_workers(ray, len(todo), workers, cpus, gpus)
        gen = _on_ray(job, todo, retries, n, cpus, gpus)
        try:
            yield n, gen
        finally:
            gen.close()


# ----------------------------------------------------------------------------------------- summary

def summary_table(report: dict) -> str:
    """The end-of-batch table: video, frames, tracks, coverage, time, status (failed: why)."""
    head = ("video", "frames", "tracks", "coverage", "time", "status")
    rows = []
    for r in report["videos"]:
        cov = "-" if r["coverage"] is None else f"{r['coverage']:.0%}"
        status = r["status"] if r["status"] != "failed" else f"failed: {r['reason']}"
        rows.append((r["name"], "-" if r["frames"] is None else str(r["frames"]),
                     "-" if r["tracks"] is None else str(r["tracks"]), cov,
                     f"{r['time_s']:.1f} s" if r["status"] == "done" else "-", status))
    widths = [max(len(h), *(len(row[k]) for row in rows)) for k, h in enumerate(head[:-1])]
    fmt = "  ".join(f"{{:{'<' if k == 0 else '>'}{w}}}" for k, w in enumerate(widths)) + "  {}"
    c = report["counts"]
    lines = [fmt.format(*head), *(fmt.format(*row) for row in rows),
             (f"{c['done']} done, {c['skipped']} skipped, {c['failed']} failed in {report['wall_s']:.1f} s "
              f"({report['mode']}, {report['workers']} worker{'s' if report['workers'] > 1 else ''})")]
    return "\n".join(lines)
