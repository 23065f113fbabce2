"""Writing labelled samples in the ``permo-synth/1`` layout, in parallel and resumably.

A sample is complete when its ``labels/NNNNNN.json`` exists: every file is written atomically and
the labels JSON is written last, so an interrupted run leaves only whole files and a resumed run
(same command) skips the complete samples and redoes the rest. Each sample depends only on
(seed, index) and the options, never on the worker count or order.
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import multiprocessing as mp
import os
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from core.errors import InputError
from core.fsio import ensure_dir, write_bytes_atomic, write_text_atomic
from core.log import get_logger, progress
from core.types import PART_NAMES, CameraIntrinsics
from synth import LAYOUT_VERSION
from synth import kitti_export as kx
from synth.npzio import write_npz
from synth.sample import CameraRig, Sample, ShapeSource, generate_sample, kitti_fields, vehicle_json

log = get_logger(__name__)

KITTI_CAM = CameraIntrinsics(fx=721.5377, fy=721.5377, cx=609.5593, cy=172.854, width=1242, height=375)
"""KITTI object benchmark camera 2 (P2 of the training calib files), 1242 x 375."""
APOLLO_FULL = CameraIntrinsics(fx=2304.54786556982, fy=2305.875668062, cx=1686.23787612802, cy=1354.98486439791,
                               width=3384, height=2710)
"""ApolloScape Camera 5 at full resolution (3384 x 2710)."""


def camera_rig(spec: str, apollo_scale: float = 0.25) -> CameraRig:
    """``kitti``, ``apollo`` (quarter resolution, 846 x 678), ``apollo-full`` or an intrinsics FILE
    (JSON/YAML with the image size, or a KITTI calib file, taken at 1242 x 375)."""
    from core.camera import load_intrinsics_file, scaled

    if spec == "kitti":
        return CameraRig("kitti", KITTI_CAM, 1.65, 0.0)
    if spec in ("apollo", "apollo-full"):
        s = 1.0 if spec == "apollo-full" else apollo_scale
        cam = APOLLO_FULL if s == 1.0 else scaled(APOLLO_FULL, round(APOLLO_FULL.width * s),
                                                   round(APOLLO_FULL.height * s))
        return CameraRig(spec, cam, 1.6, 4.0)
    p = Path(spec)
    if not p.exists():
        raise InputError(f"--camera {spec!r}: not 'kitti', 'apollo', 'apollo-full' or an existing intrinsics file")
    cam = load_intrinsics_file(p, image_size=(KITTI_CAM.width, KITTI_CAM.height))  # KITTI calib: KITTI size
    if cam.dist is not None:
        raise InputError(f"--camera {spec}: distortion is not rendered; give undistorted intrinsics")
    return CameraRig(p.stem, cam, 1.65, 0.0)


def rig_json(rig: CameraRig) -> dict:
    c = rig.intrinsics
    return {"name": rig.name, "fx": c.fx, "fy": c.fy, "cx": c.cx, "cy": c.cy, "width": c.width,
            "height": c.height, "height_m": rig.height_m, "pitch_deg": rig.pitch_deg}


def stem(index: int) -> str:
    return f"{index:06d}"


SAMPLE_FILES = ("image_2/{s}.png", "instance/{s}.png", "part/{s}.png", "dense/{s}.npz", "label_2/{s}.txt",
                "calib/{s}.txt", "apollo/car_poses/{s}.json", "labels/{s}.json")
# (plus apollo/car_models/{s}_II.ply, one mesh per vehicle, referenced by the pose file)
"""Files of one sample (``labels`` last: it marks the sample complete)."""


def _png(img: np.ndarray, png_filter: str = "up") -> bytes:
    """Lossless PNG, fast: run-length zlib strategy (twice as fast as the default, files no larger)
    and one fixed row filter instead of libpng's per-row search over all five (half the remaining
    time). ``avg`` for photos (files 0.5 % larger than the search's), ``up`` for label maps."""
    params = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE]
    if hasattr(cv2, "IMWRITE_PNG_FILTER"):  # OpenCV >= 4.10
        params += [cv2.IMWRITE_PNG_FILTER, {"up": cv2.IMWRITE_PNG_FILTER_UP,
                                            "avg": cv2.IMWRITE_PNG_FILTER_AVG}[png_filter]]
    ok, buf = cv2.imencode(".png", img, params)
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def json_lines(doc: dict) -> str:
    """``doc`` as JSON with sorted keys, one line per top-level key and one per element of a list of
    objects (each vehicle): still easy to read and diff, and written by the C encoder (the indenting
    encoder is pure Python, three times slower on a labels file)."""
    parts = []
    for k in sorted(doc):
        v = doc[k]
        if isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            body = ",\n  ".join(json.dumps(x, sort_keys=True) for x in v)
            parts.append(f" {json.dumps(k)}: [\n  {body}\n ]")
        else:
            parts.append(f" {json.dumps(k)}: {json.dumps(v, sort_keys=True)}")
    return "{\n" + ",\n".join(parts) + "\n}\n"


def apollo_mesh_ply(v) -> bytes:
    """Binary PLY of the vehicle mesh in the ApolloCar3D-style car frame (x right, y down, z forward,
    origin at the 3D box centre), matching the ``pose`` of the Apollo pose file."""
    from synth.sample import R_APOLLO_CAR_FROM_VEHICLE

    ctr = (v.box_lo + v.box_hi) / 2
    va = (v.spec.mesh.vertices.astype(np.float64) - ctr) @ R_APOLLO_CAR_FROM_VEHICLE.T
    f = v.spec.mesh.faces
    head = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(va)}\nproperty float x\nproperty float y\n"
            f"property float z\nelement face {len(f)}\nproperty list uchar int vertex_indices\nend_header\n").encode()
    fb = np.zeros(len(f), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    fb["n"] = 3
    fb["i"] = f
    return head + va.astype("<f4").tobytes() + fb.tobytes()


def write_sample(out: Path, s: Sample, keypoint_names) -> None:
    st = stem(s.index)
    cam = s.rig.intrinsics
    write_bytes_atomic(out / "image_2" / f"{st}.png", _png(cv2.cvtColor(s.rgb, cv2.COLOR_RGB2BGR), "avg"))
    write_bytes_atomic(out / "instance" / f"{st}.png", _png(s.labels.instance))
    write_bytes_atomic(out / "part" / f"{st}.png", _png(s.labels.part))
    write_npz(out / "dense" / f"{st}.npz", {"uv": s.labels.uv, "depth": s.labels.depth}, stored=("depth",),
              nan_runs=("uv",))
    write_text_atomic(out / "label_2" / f"{st}.txt", kx.label_text([kitti_fields(v, cam) for v in s.vehicles]))
    write_text_atomic(out / "calib" / f"{st}.txt", kx.calib_text(cam))
    vj = [vehicle_json(v, cam, keypoint_names) for v in s.vehicles]
    cars = []
    for d, v in zip(vj, s.vehicles):
        mesh_name = f"{st}_{d['instance_id']:02d}.ply"
        write_bytes_atomic(out / "apollo" / "car_models" / mesh_name, apollo_mesh_ply(v))
        cars.append({"mesh": f"../car_models/{mesh_name}", "instance_id": d["instance_id"], "pose": d["apollo_pose"],
                     "area": d["visible_px"], "visible_rate": round(1.0 - d["occlusion"], 6), "type": d["type"],
                     "shape_coeffs": d["shape_coeffs"]})
    write_text_atomic(out / "apollo" / "car_poses" / f"{st}.json", kx.apollo_json(cars))
    r6 = lambda a: [round(float(x), 6) for x in np.asarray(a).reshape(-1)]
    doc = {
        "format": LAYOUT_VERSION, "index": s.index, "seed": s.seed, "camera": rig_json(s.rig),
        "T_world_from_cam": [r6(r) for r in s.T_world_from_cam], "scenario": s.scenario,
        "road": s.road.to_json(), "environment": s.env.to_json(), "sensor": s.sensor_info,
        "vehicles": vj, **s.extra,
    }
    write_text_atomic(out / "labels" / f"{st}.json", json_lines(doc))


def remove_stale_temporaries(out: Path) -> int:
    """Delete temporary files a killed run left behind (``.NAME.XXXX.part.EXT`` from atomic writes)."""
    n = 0
    for p in out.rglob(".*.part.*"):
        if p.is_file():
            p.unlink(missing_ok=True)
            n += 1
    return n


def is_complete(out: Path, index: int) -> bool:
    st = stem(index)
    return all((out / f.format(s=st)).is_file() for f in SAMPLE_FILES)


# ----------------------------------------------------------------------------------------------
# Model and workers
# ----------------------------------------------------------------------------------------------


def default_model_factory():
    """The project's default deformable vehicle model (``perceive.vehicle_model``)."""
    from perceive.vehicle_model import load_default_model

    return load_default_model()


@dataclass(frozen=True)
class GenConfig:
    rig: CameraRig
    seed: int
    min_vehicles: int = 1
    max_vehicles: int = 25


_W: dict = {}


def _load_state(model_factory, cfg: GenConfig, out: str, cad) -> None:
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    model = model_factory()
    _W.update(shapes=ShapeSource(model, cad), cfg=cfg, out=Path(out),
              kp=tuple(getattr(model.template, "keypoint_names", ())))


def _init_worker(model_factory, cfg: GenConfig, out: str, cad) -> None:
    cv2.setNumThreads(1)
    _load_state(model_factory, cfg, out, cad)


def _one_blas_thread() -> None:
    """Shrink the OpenBLAS pools of this process to one thread. A forked worker inherits pools sized
    to every core before its environment could say otherwise; with one worker per core their
    spinning threads only cost CPU time (the vehicle PCA product is the one sizeable BLAS call)."""
    try:
        with open("/proc/self/maps") as f:
            libs = {ln.split()[-1] for ln in f if "openblas" in ln and ".so" in ln}
    except OSError:
        return
    for path in sorted(libs):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for name in ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads",
                     "openblas_set_num_threads64_", "openblas_set_num_threads"):
            fn = getattr(lib, name, None)
            if fn is not None:
                fn(1)
                break


def _init_forked_worker() -> None:
    cv2.setNumThreads(1)
    _one_blas_thread()


def can_fork_workers() -> bool:
    """Workers may be forked from this process: fork exists and no OpenGL context was made here
    (llvmpipe's threads do not survive a fork; each worker creates its own context on first use)."""
    from perceive.render import raster

    return sys.platform.startswith("linux") and "fork" in mp.get_all_start_methods() and not raster.has_context()


def _make(index: int) -> tuple[int, int, float, float]:
    """Make and write one sample: (index, vehicles, wall seconds, CPU seconds of this process)."""
    t, c = time.perf_counter(), time.process_time()
    cfg: GenConfig = _W["cfg"]
    s = generate_sample(_W["shapes"], cfg.rig, cfg.seed, index, cfg.min_vehicles, cfg.max_vehicles)
    write_sample(_W["out"], s, _W["kp"])
    return index, len(s.vehicles), time.perf_counter() - t, time.process_time() - c


def manifest(cfg: GenConfig, count: int, model_info: dict, cad: list | None) -> dict:
    return {
        "format": LAYOUT_VERSION, "kind": "images", "seed": cfg.seed, "count": count,
        "camera": rig_json(cfg.rig), "min_vehicles": cfg.min_vehicles, "max_vehicles": cfg.max_vehicles,
        "model": model_info, "cad_sources": [c[0] for c in cad] if cad else [],
        "part_names": list(PART_NAMES),
        "files": [f.replace("{s}", "NNNNNN") for f in SAMPLE_FILES] + ["apollo/car_models/NNNNNN_II.ply"],
    }


def _check_manifest(out: Path, m: dict) -> None:
    p = out / "manifest.json"
    if not p.exists():
        return
    try:
        old = json.loads(p.read_text())
    except (OSError, json.JSONDecodeError):
        raise InputError(f"{p} is unreadable; remove it or choose another --out") from None
    keys = ("format", "kind", "seed", "camera", "min_vehicles", "max_vehicles", "model", "cad_sources")
    diff = [k for k in keys if old.get(k) != m.get(k)]
    if diff:
        raise InputError(f"{out} holds a dataset made with other options ({', '.join(diff)} differ); "
                         "use the same options to resume, or another --out")


@contextlib.contextmanager
def single_threaded_children():
    """Environment for worker processes: one thread each for BLAS/OpenMP (the workers are the
    parallelism; nested thread pools only oversubscribe the cores)."""
    keys = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
    old = {k: os.environ.get(k) for k in keys}
    for k in keys:
        os.environ.setdefault(k, "1")
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def generate_dataset(out_dir: str | Path, count: int, cfg: GenConfig, workers: int = 2,
                     model_factory: Callable = default_model_factory, cad=None,
                     model_info: dict | None = None) -> dict:
    """Make samples 0..count-1 in ``out_dir`` (skipping complete ones). Returns run statistics."""
    if count < 1:
        raise InputError("--count must be at least 1")
    out = ensure_dir(out_dir)
    m = manifest(cfg, count, model_info or {}, cad)
    _check_manifest(out, m)
    write_text_atomic(out / "manifest.json", json.dumps(m, indent=1, sort_keys=True))
    remove_stale_temporaries(out)
    todo = [i for i in range(count) if not is_complete(out, i)]
    skipped = count - len(todo)
    if skipped:
        log.info("resuming: %d of %d samples already complete", skipped, count)
    t0 = time.perf_counter()
    start_cpu = None  # CPU seconds spent before the workers could start, when known
    done: list[tuple[int, int, float]] = []
    if todo:
        workers = max(1, min(int(workers), len(todo)))
        if workers == 1:
            _init_worker(model_factory, cfg, str(out), cad)
            for i in progress(todo, total=len(todo), desc="synth", unit="img"):
                done.append(_make(i))
        elif can_fork_workers():
            # The model is loaded once, here, and the workers share it (and every import) by forking:
            # no per-worker start-up beyond the fork. Samples depend only on (seed, index), so what the
            # parent has cached before the fork cannot change them.
            # The sensor-noise bank (fixed, the same for every sample) is made meanwhile in a thread
            # (numpy's generator runs without the GIL) and shared too: 0.1 s off each worker's start.
            from synth.render import _noise_bank

            c0 = time.process_time()
            bank = threading.Thread(target=_noise_bank, daemon=True)
            bank.start()
            _load_state(model_factory, cfg, str(out), cad)
            bank.join()
            start_cpu = time.process_time() - c0
            try:
                with mp.get_context("fork").Pool(workers, initializer=_init_forked_worker) as pool:
                    done.extend(progress(pool.imap_unordered(_make, todo), total=len(todo), desc="synth",
                                         unit="img"))
            finally:
                _W.clear()
        else:
            ctx = mp.get_context("spawn")
            with single_threaded_children(), ctx.Pool(workers, initializer=_init_worker,
                                                      initargs=(model_factory, cfg, str(out), cad)) as pool:
                done.extend(progress(pool.imap_unordered(_make, todo), total=len(todo), desc="synth", unit="img"))
    wall = time.perf_counter() - t0
    return {"made": len(done), "skipped": skipped, "wall_s": wall,
            "sample_s": sorted(d[2] for d in done), "sample_cpu_s": sorted(d[3] for d in done),
            "vehicles": sum(d[1] for d in done), "workers": workers if todo else 0, "start_cpu_s": start_cpu}
