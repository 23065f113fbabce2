"""``permo bench capture``: per-stage cost of the whole capture against the number of vehicles, and
its memory against the length of the video.

The clips are fixed (seed :data:`BENCH_SEED`, KITTI camera 1242x375, static camera): the road,
light and background of that seed's ``permo synth video`` clip (two lanes each way, parking strips),
with its traffic replaced by N vehicles in slots from 10 m ahead spread over the lanes (nearest first, so the 5 vehicles of N=5 are among the 10 of N=10), driving slowly (1-2 m/s) so
that they stay in view for the whole clip, or parked. Each clip is rendered once into
``~/.cache/permo-capture/bench`` (``$PERMO_CACHE``), keyed by its parameters; only the frames (PNG,
lossless, read one at a time) and the KITTI ``label_2`` boxes (for ``--detector gt``) are kept.

Every measurement runs in a fresh process (peak memory is the process's peak RSS, which includes the
models), ``--repeat`` times; the table shows medians over the runs of each run's per-frame median.

The memory check streams a long video in which vehicles keep coming and going, without holding
frames: its clip (:func:`traffic_states`, same road, light and seed) is periodic traffic. N vehicles
drive at :data:`TRAFFIC_SPEED_MPS` round the driving lanes (ego direction away from the camera,
oncoming towards it), each on a loop of the clip's length in time: it enters the view (near the
camera, or far ahead), crosses it and leaves (behind the camera, or far ahead), then comes round
again out of view. After the clip's L frames every vehicle is back where it started, so the stream
(frame k is clip frame k mod L) is continuous, and every vehicle is a new track on every pass: a
1,000-frame stream of 4 vehicles sees some 40 tracks start and end. The timing clips' traffic
stays in view; played forwards and backwards (:class:`PingPongReader`) they make a long stream in
which few tracks come and go.

The command line (``permo bench capture``) is :mod:`permo_cli.bench`.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.errors import InputError
from core.log import get_logger

log = get_logger(__name__)

BENCH_SEED = 5
"""Road with two lanes each way and parking on both sides, daylight."""
BENCH_FRAMES = 100
"""Frames rendered per bench clip (longer streams loop over them)."""
FPS = 10.0
STAGES = ("detect", "dense", "fit", "texture", "ego_motion", "track", "refit", "frame")


# --------------------------------------------------------------------------------------------
# The fixed clips
# --------------------------------------------------------------------------------------------


def bench_slots(road) -> list[tuple[float, float, float, float, bool]]:
    """(x0, y, yaw, speed, parked) of every slot, nearest first: rows 10, 18, ... m ahead over the
    road's ego-direction lanes, oncoming lanes and parking strips (staggered by lane so that a
    vehicle does not stand exactly behind the one in front; oncoming vehicles start 12 m farther,
    as they come closer during the clip)."""
    lanes = [(road.lane_center(k), 0.0, 1.5 + 0.5 * k, False) for k in range(road.lanes_ego)]
    lanes += [(road.lane_center(-(k + 1)), np.pi, 0.8, False) for k in range(road.lanes_oncoming)]
    if road.parking_right > 0:
        lanes.append((road.y_right_edge + 1.2, 0.0, 0.0, True))
    if road.parking_left > 0:
        lanes.append((road.y_left_edge - 1.2, np.pi, 0.0, True))
    slots = []
    for row in range(8):
        for k, (y, yaw, v, parked) in enumerate(lanes):
            x = 10.0 + 8.0 * row + 2.0 * k + (12.0 if yaw != 0.0 and not parked else 0.0)
            slots.append((x, y, yaw, v, parked))
    return sorted(slots, key=lambda s: (s[0], abs(s[1])))


MAX_VEHICLES = 36


TRAFFIC_SPEED_MPS = 8.0
"""Speed of the memory check's traffic: a loop of 80 m over a 100-frame clip at 10 frames/s."""
TRAFFIC_BEHIND_M = 12.0
"""The traffic loop's near end, metres behind the camera (out of view: vehicles come round there)."""


def traffic_states(road, n_vehicles: int, frames: int = BENCH_FRAMES) -> np.ndarray:
    """(frames, N, 4) x, y, yaw, speed of the memory check's periodic traffic (see the module
    docstring): vehicle j on driving lane j mod (number of lanes), its lane's vehicles evenly spaced
    on a loop of length ``TRAFFIC_SPEED_MPS * frames / FPS`` from ``TRAFFIC_BEHIND_M`` behind the
    camera; positions at frame ``frames`` are those of frame 0."""
    lanes = [(road.lane_center(k), 1.0) for k in range(road.lanes_ego)]
    lanes += [(road.lane_center(-(k + 1)), -1.0) for k in range(road.lanes_oncoming)]
    period = TRAFFIC_SPEED_MPS * frames / FPS
    t = np.arange(frames) / FPS
    out = np.zeros((frames, n_vehicles, 4))
    for j in range(n_vehicles):
        lane = j % len(lanes)
        y, d = lanes[lane]
        in_lane = len(range(lane, n_vehicles, len(lanes)))
        # lanes staggered so that vehicles do not enter the view together
        phase = (j // len(lanes) + lane / len(lanes)) / in_lane
        s = np.mod(phase * period + TRAFFIC_SPEED_MPS * t, period)
        x = -TRAFFIC_BEHIND_M + (s if d > 0 else period - s)
        out[:, j] = np.stack([x, np.full(frames, y), np.full(frames, 0.0 if d > 0 else np.pi),
                              np.full(frames, TRAFFIC_SPEED_MPS)], 1)
    return out


class BenchWorld:
    """A :class:`synth.video.ClipWorld` (road, light, background and rendering of the seed)
    whose traffic is replaced by N scripted vehicles at constant speed: in the slots of
    :func:`bench_slots`, or (``traffic``) the periodic traffic of :func:`traffic_states`."""

    def __init__(self, model, n_vehicles: int, frames: int = BENCH_FRAMES, seed: int = BENCH_SEED,
                 traffic: bool = False):
        from synth.dataset import camera_rig
        from synth.sample import sample_rng
        from synth.video import Agent, ClipWorld, VideoConfig

        self._world = w = ClipWorld(model, VideoConfig(camera_rig("kitti"), seed, frames, FPS, False))
        slots = bench_slots(w.road)[:MAX_VEHICLES]
        if not 1 <= n_vehicles <= len(slots):
            raise InputError(f"--vehicles must be between 1 and {len(slots)}, got {n_vehicles}")
        rng = sample_rng(seed, 10**9 + 1)
        agents, states = [], np.zeros((frames, n_vehicles, 4))
        t = np.arange(frames) / FPS
        for k, (x0, y, yaw, v, parked) in enumerate(slots[:n_vehicles]):
            states[:, k] = np.stack([x0 + v * np.cos(yaw) * t, np.full(frames, y), np.full(frames, yaw),
                                     np.full(frames, v)], 1)
        if traffic:
            states = traffic_states(w.road, n_vehicles, frames)
        for k in range(n_vehicles):
            spec = w.shapes.sample(rng, w.env.night)
            x0, y, yaw, v = states[0, k]
            agents.append(Agent(spec, np.array([[x0, y], [x0 + 1, y]]), x0, y, yaw, v, v, 0.6 * spec.dims[0],
                                parked=bool(v == 0.0)))
        w.agents, w.states = agents, states
        w.red_until = -1.0

    def render(self, f: int):
        return self._world.render_frame(f)


_BW: dict = {}


def _init_worker(n: int, frames: int, seed: int, out: str, traffic: bool = False) -> None:
    import cv2

    from synth.dataset import default_model_factory

    cv2.setNumThreads(1)
    _BW.update(world=BenchWorld(default_model_factory(), n, frames, seed, traffic), out=Path(out))


def _render(f: int) -> int:
    import cv2

    from core.fsio import write_bytes_atomic, write_text_atomic
    from synth import kitti_export as kx
    from synth.dataset import _png, stem
    from synth.sample import kitti_fields

    s = _BW["world"].render(f)
    out = _BW["out"]
    cam = s.rig.intrinsics
    write_text_atomic(out / "label_2" / f"{stem(f)}.txt", kx.label_text([kitti_fields(v, cam) for v in s.vehicles]))
    write_bytes_atomic(out / "image_2" / f"{stem(f)}.png", _png(cv2.cvtColor(s.rgb, cv2.COLOR_RGB2BGR)))
    return f


def bench_clip(n_vehicles: int, frames: int = BENCH_FRAMES, seed: int = BENCH_SEED, workers: int = 2,
               traffic: bool = False) -> Path:
    """The cached bench clip with ``n_vehicles`` (rendered on first use): folder with image_2/ and
    label_2/, complete when ``done.json`` exists. ``traffic``: the memory check's periodic traffic."""
    from core.fsio import ensure_dir, user_cache_root, write_text_atomic
    from synth import generator_fingerprint
    from synth.dataset import single_threaded_children, stem

    kind = "traffic" if traffic else "kitti"
    d = user_cache_root() / "bench" / f"{kind}_n{n_vehicles}_f{frames}_s{seed}_{generator_fingerprint()}"
    if (d / "done.json").is_file():
        return d
    ensure_dir(d)
    todo = [f for f in range(frames) if not ((d / "image_2" / f"{stem(f)}.png").is_file()
                                             and (d / "label_2" / f"{stem(f)}.txt").is_file())]
    log.info("rendering the %d-vehicle bench clip into %s (once, %d frames)", n_vehicles, d, len(todo))
    if todo:
        import multiprocessing as mp

        with single_threaded_children(), mp.get_context("spawn").Pool(
                max(1, min(workers, len(todo))), initializer=_init_worker,
                initargs=(n_vehicles, frames, seed, str(d), traffic)) as pool:
            for _ in pool.imap_unordered(_render, todo):
                pass
    write_text_atomic(d / "done.json", json.dumps({"vehicles": n_vehicles, "frames": frames, "seed": seed,
                                                  "fps": FPS, "traffic": traffic}) + "\n")
    return d


# --------------------------------------------------------------------------------------------
# One measurement (in its own process)
# --------------------------------------------------------------------------------------------


class PingPongReader:
    """A :class:`core.frames.FrameReader` look-alike that streams ``length`` frames from a clip's
    ``image_2`` PNGs by playing it forwards and backwards (``loop``: forwards, over and over, for a
    periodic clip), decoding one frame at a time (nothing is held)."""

    loop = False

    def __init__(self, clip: Path, length: int, loop: bool = False):
        from core.frames import FrameReader

        self._inner = FrameReader(Path(clip) / "image_2", folder_fps=FPS)
        self.info = self._inner.info
        self.path = self._inner.path
        self.length = int(length)
        self.clip_len = len(self._inner)
        self.loop = loop

    def __len__(self) -> int:
        return self.length

    def source_frame(self, k: int) -> int:
        """Clip frame shown as stream frame ``k``."""
        if self.loop:
            return k % self.clip_len
        period = 2 * self.clip_len - 2 if self.clip_len > 1 else 1
        j = k % period
        return j if j < self.clip_len else period - j

    def __iter__(self):
        import cv2

        for k in range(self.length):
            f = self._inner._files[self.source_frame(k)]
            bgr = cv2.imread(str(f))
            if bgr is None:
                raise InputError(f"{f} cannot be decoded")
            yield k, k / self.info.fps, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def _rss_mb() -> float:
    """Current resident set size of this process, MiB (Linux /proc; NaN elsewhere)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError):
        return float("nan")


class _RssProbe:
    """Capture frame hook that samples the RSS (and stores nothing per frame but one float)."""

    def __init__(self) -> None:
        self.rss: list[float] = []
        self.fitted: list[int] = []

    def log_frame(self, frame, res, states, T_wc) -> None:
        self.rss.append(_rss_mb())
        self.fitted.append(len(res.perception.vehicles))

    def log_tracks(self, scene) -> None:
        pass


def capture_config(spec: dict, height_m: float):
    """The capture configuration a measurement's ``spec`` names (detector, fit preset, texture, camera
    motion), the preset names resolved here; the camera stands ``height_m`` over the road, level."""
    from perceive.config import REAL_SIZE_PRIOR, CameraConfig, NetworkConfig, PerceiveConfig
    from perceive.detect import detect_settings
    from perceive.fitting.config import fit_config
    from scenes.config import CaptureConfig

    fit = fit_config(spec["fit"], REAL_SIZE_PRIOR)  # permo-capture's size prior
    pcfg = PerceiveConfig(detect=detect_settings(spec["detector"]), fit=fit, texture=spec["texture"],
                          network=NetworkConfig(device="cpu"))
    return CaptureConfig(perceive=pcfg, camera=CameraConfig(height_m=height_m, pitch_rad=0.0),
                         camera_motion=spec["camera_motion"])


def measure(spec: dict) -> dict:
    """Run one capture as ``spec`` says: vehicles, frames, detector, texture, fit, camera_motion,
    threads, and optionally clip_frames (length of the rendered clip, default :data:`BENCH_FRAMES`) and
    traffic (stream the memory check's periodic traffic, looped forwards)."""
    import torch

    from scenes.capture import capture
    from synth.dataset import camera_rig

    torch.set_num_threads(int(spec.get("threads", 2)))
    traffic = bool(spec.get("traffic", False))
    clip = bench_clip(spec["vehicles"], spec.get("clip_frames", BENCH_FRAMES), traffic=traffic)
    reader = PingPongReader(clip, spec["frames"], loop=traffic)
    rig = camera_rig("kitti")
    cam = rig.intrinsics
    labels = None
    tmp = None
    if spec["detector"] == "gt":
        # The gt detector reads label_2/<frame>.txt: give each stream frame its clip frame's boxes.
        tmp = tempfile.TemporaryDirectory(prefix="permo-bench-labels-")
        for k in range(spec["frames"]):
            src = clip / "label_2" / f"{reader.source_frame(k):06d}.txt"
            os.symlink(src, Path(tmp.name) / f"{k:06d}.txt")
        labels = tmp.name
    cfg = capture_config(spec, rig.height_m)
    probe = _RssProbe()
    t0 = time.perf_counter()
    try:
        res = capture(reader, cam, cfg, rerun_logger=probe, labels=labels)
    finally:
        if tmp is not None:
            tmp.cleanup()
    wall = time.perf_counter() - t0
    k100 = min(len(probe.rss), 100) - 1
    return {"spec": spec, "frames": res.frames, "wall_s": wall, "timings_ms": res.timings_ms,
            "peak_rss_mb": res.peak_rss_mb, "rss_at_frame_100_mb": probe.rss[k100], "rss_last_mb": probe.rss[-1],
            "fitted_per_frame": float(np.mean(probe.fitted)), "tracks": len(res.scene.tracks)}


def run_measurement(spec: dict) -> dict:
    """:func:`measure` in a fresh Python process (so its peak RSS is its own)."""
    r = subprocess.run([sys.executable, "-m", "benchmarks.capture.bench_capture", json.dumps(spec)], check=False, capture_output=True,
                       text=True)
    if r.returncode != 0:
        raise RuntimeError(f"bench run {spec} failed:\n{r.stderr[-3000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


# --------------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------------


def _ints(text: str, what: str) -> list[int]:
    try:
        v = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise InputError(f"{what} must be comma-separated integers, got {text!r}") from None
    if any(x < 1 for x in v):
        raise InputError(f"{what} must be positive, got {text!r}")
    return v


def _load() -> str:
    try:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "n/a"


@dataclass(frozen=True)
class CaptureBenchJob:
    """``permo bench capture``: the clips, stages and memory check timed."""

    vehicles: str
    """Vehicle counts, comma-separated."""
    frames: int
    """Frames per timing run."""
    repeat: int
    """Runs per configuration (median)."""
    detector: str
    """2D detection backend."""
    fit: str
    """Fitting preset."""
    texture: bool
    """Also extract textures."""
    camera_motion: str
    """'estimate' or 'static'."""
    threads: int
    """Torch intra-op threads."""
    memory_frames: str
    """Stream lengths of the memory check, comma-separated ('' to skip it)."""
    memory_vehicles: int
    """Vehicles in the memory check."""
    memory_detector: str
    """Detector of the memory check."""


def run(job: CaptureBenchJob) -> dict:
    counts = _ints(job.vehicles, "--vehicles")
    mem_frames = _ints(job.memory_frames, "--memory-frames") if job.memory_frames.strip() else []
    if job.frames < 2 or job.repeat < 1 or job.threads < 1:
        raise InputError("--frames must be at least 2, --repeat and --threads at least 1")
    if any(n > MAX_VEHICLES for n in counts + [job.memory_vehicles]):
        raise InputError(f"at most {MAX_VEHICLES} vehicles")
    for n in sorted(set(counts)):
        bench_clip(n)  # render (once) before timing anything
    if mem_frames:
        bench_clip(job.memory_vehicles, traffic=True)
    base = {"detector": job.detector, "fit": job.fit, "texture": job.texture, "camera_motion": job.camera_motion,
            "threads": job.threads}
    rows = []
    for n in counts:
        runs = []
        for k in range(job.repeat):
            load = _load()
            r = run_measurement({**base, "vehicles": n, "frames": job.frames})
            r["load_before"] = load
            runs.append(r)
            log.info("%d vehicles, run %d: %.0f ms per frame (load %s)", n, k + 1, r["timings_ms"]["frame"], load)
        rows.append(_summary(n, runs))
    mem = []
    for fr in mem_frames:
        load = _load()
        r = run_measurement({**base, "detector": job.memory_detector, "texture": False, "vehicles": job.memory_vehicles,
                             "frames": fr, "traffic": True})
        r["load_before"] = load
        mem.append(r)
    rep = {"config": base, "frames_per_run": job.frames, "repeat": job.repeat, "rows": rows, "memory": mem,
           "load_after": _load(), "cpus": os.cpu_count()}
    return rep


def _summary(n: int, runs: list[dict]) -> dict:
    med = {s: float(np.median([r["timings_ms"].get(s, 0.0) for r in runs])) for s in STAGES}
    return {"vehicles": n, "ms_per_frame": med, "fps": 1000.0 / med["frame"] if med["frame"] > 0 else None,
            "fitted_per_frame": float(np.median([r["fitted_per_frame"] for r in runs])),
            "peak_rss_mb": float(np.median([r["peak_rss_mb"] for r in runs])),
            "runs_frame_ms": [r["timings_ms"]["frame"] for r in runs], "load": [r["load_before"] for r in runs]}


def format_table(rep: dict, job: CaptureBenchJob | None = None) -> str:
    c = rep["config"]
    lines = [(f"permo bench capture: detector {c['detector']}, fit {c['fit']}, texture {'on' if c['texture'] else 'off'}, "
             f"camera motion {c['camera_motion']}, {rep['frames_per_run']} frames x {rep['repeat']} runs, "
             f"medians (ms per frame)"),
             ("| vehicles | fitted/frame | detect | dense | fit | texture | ego_motion | track | refit | total | frames/s "
              "| peak RSS MB |"),
             "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rep["rows"]:
        m = r["ms_per_frame"]
        lines.append(f"| {r['vehicles']} | {r['fitted_per_frame']:.1f} | {m['detect']:.0f} | {m['dense']:.0f} | "
                     f"{m['fit']:.0f} | {m['texture']:.0f} | {m['ego_motion']:.0f} | {m['track']:.1f} | "
                     f"{m['refit']:.1f} | {m['frame']:.0f} | {r['fps']:.2f} | {r['peak_rss_mb']:.0f} |")
    if rep["memory"]:
        lines += ["", ("| stream frames | vehicles | tracks | detector | ms/frame | RSS at frame 100 MB "
                       "| RSS at end MB | peak RSS MB |"),
                  "|---:|---:|---:|---|---:|---:|---:|---:|"]
        for r in rep["memory"]:
            s = r["spec"]
            lines.append(f"| {r['frames']} | {s['vehicles']} | {r['tracks']} | {s['detector']} | "
                         f"{r['timings_ms']['frame']:.0f} | "
                         f"{r['rss_at_frame_100_mb']:.0f} | {r['rss_last_mb']:.0f} | {r['peak_rss_mb']:.0f} |")
    lines.append(f"load average after: {rep['load_after']} on {rep['cpus']} CPUs")
    return "\n".join(lines)


if __name__ == "__main__":  # one measurement, JSON on the last line of stdout (see run_measurement)
    from core.log import setup_logging

    setup_logging(0, True)
    print(json.dumps(measure(json.loads(sys.argv[1]))))
