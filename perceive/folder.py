"""The ``permo perceive IMAGE... | DIR`` job: every vehicle of each image with its mask, parts, type, 6-DoF pose
and shape.

All inputs (images, intrinsics, output paths) are checked before any model is loaded, so a wrong
argument fails in well under a second; the models are then loaded once for all images.
"""

from __future__ import annotations

import json
import math
import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from core.errors import InputError
from core.fsio import (
    check_distinct_outputs,
    check_output_dir,
    check_output_file,
    ensure_dir,
    write_text_atomic,
)
from core.log import get_logger
from core.vehicle_class import KITTI_CLASS, apparent_height_m, reconstructed_class
from perceive.config import CameraConfig, PerceiveConfig
from perceive.runtime import loading_models

log = get_logger(__name__)

KITTI_CAMERA_HEIGHT_M = 1.65
"""Height of KITTI's camera over the road (the rig's documented 1.65 m)."""
INTRINSICS_SUFFIXES = (".txt", ".json", ".yaml", ".yml")
"""What an ``--intrinsics`` folder may hold, one file per image stem (tried in this order)."""
PLAUSIBLE_HEIGHT_M = (0.3, 6.0)
"""An estimated camera height outside this range is rejected (as permo-capture does)."""
UNCERTAIN_HEIGHT_STD_M = 0.1
"""A height estimate with a larger bootstrap spread is used but said to be uncertain (permo-capture's
calibration target)."""


@dataclass(frozen=True)
class PerceiveJob:
    """One ``permo perceive`` run, typed (:func:`permo_cli.perceive.perceive_job_from_args` makes it
    from the command line): the images, where their results go, the configuration."""

    inputs: tuple[str, ...]
    """Image files or folders of images."""
    config: PerceiveConfig = field(default_factory=PerceiveConfig)
    camera: CameraConfig | None = field(default_factory=lambda: CameraConfig(height_m=None, pitch_rad=None))
    """The camera over the road: None values estimated per image (KITTI's rig with a KITTI calib);
    None for no ground prior."""
    out: str | None = None
    """Result JSON of the one image; or ``out_dir``."""
    out_dir: str | None = None
    """One STEM.json per image."""
    kitti: str | None = None
    """KITTI label lines (a file, or a folder with ``out_dir``)."""
    viz: str | None = None
    """Overlay PNG (a file, or a folder with ``out_dir``)."""
    assets_dir: str | None = None
    """Texture atlas and confidence PNGs (in DIR/STEM/ with ``out_dir``)."""
    debug_texture: bool = False
    """With ``assets_dir``: the four-stage texture figure too."""
    intrinsics: str | None = None
    """Intrinsics file for every image, or a folder of one per image stem."""
    fov: float | None = None
    """Horizontal field of view, degrees, where no intrinsics are given."""
    labels: str | None = None
    """KITTI label_2 folder (or file) of the ground-truth detector."""
    overwrite: bool = False


@dataclass(frozen=True)
class Job:
    """One image to perceive and where its results go (all checked before any model loads)."""

    image: Path
    """The image file."""
    width: int
    """Image width, pixels (from its header)."""
    height: int
    """Image height, pixels."""
    intrinsics: Path | None
    """Its intrinsics file, or None (--fov or assumed)."""
    out: Path
    """Result JSON."""
    kitti: Path | None
    """KITTI label lines, or None."""
    viz: Path | None
    """Overlay PNG, or None."""
    assets: Path | None
    """Texture folder, or None."""


def _image_size(path: Path) -> tuple[int, int]:
    """(width, height) from the image header, after checking the file is whole (PIL's verify reads its
    chunks and checksums without decoding pixels): cheap, so every input is checked before any model loads."""
    from PIL import Image, UnidentifiedImageError

    from core.frames import undecodable_image

    try:
        with Image.open(path) as im:
            size, mode = (int(im.width), int(im.height)), im.mode
            im.verify()
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError):
        raise InputError(undecodable_image(path)) from None
    if mode == "F":
        raise InputError(undecodable_image(path))
    return size


def collect_images(inputs: list[str]) -> list[Path]:
    """Image files of the arguments (folders expanded, sorted); InputError for anything else."""
    from core.frames import IMAGE_SUFFIXES

    out: list[Path] = []
    for arg in inputs:
        p = Path(arg)
        if not p.exists():
            raise InputError(f"image {p} does not exist")
        if p.is_dir():
            files = sorted(f for f in p.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES and f.is_file())
            if not files:
                raise InputError(f"folder {p} holds no images ({', '.join(IMAGE_SUFFIXES)})")
            out += files
        elif p.suffix.lower() in IMAGE_SUFFIXES:
            out.append(p)
        else:
            raise InputError(f"{p} is not an image (permo perceive takes {', '.join(IMAGE_SUFFIXES)} files or "
                             "folders of them; use permo-capture for a video)")
    stems: dict[str, Path] = {}
    for f in out:
        if f.stem in stems and stems[f.stem].resolve() != f.resolve():
            raise InputError(f"images {stems[f.stem]} and {f} have the same name {f.stem}; their results "
                             "would overwrite each other")
        stems.setdefault(f.stem, f)
    # The same file given twice (a folder and one of its images) is done once.
    seen, unique = set(), []
    for f in out:
        if f.resolve() not in seen:
            seen.add(f.resolve())
            unique.append(f)
    return unique


def intrinsics_for(image: Path, intrinsics: str | None) -> Path | None:
    """The intrinsics file of ``image``: the one file given, or its stem's file in a folder."""
    if intrinsics is None:
        return None
    p = Path(intrinsics)
    if not p.is_dir():
        return p
    for suffix in INTRINSICS_SUFFIXES:
        f = p / f"{image.stem}{suffix}"
        if f.is_file():
            return f
    raise InputError(f"--intrinsics folder {p} has no {image.stem}.txt/.json/.yaml for image {image}")


def plan_jobs(pjob: PerceiveJob) -> list[Job]:
    """One :class:`Job` per image of ``pjob``, every output path checked."""
    images = collect_images(pjob.inputs)
    if pjob.out is not None and len(images) > 1:
        raise InputError(f"{len(images)} images given: use --out-dir DIR (one JSON per image) instead of --out")
    if pjob.debug_texture and not pjob.assets_dir:
        raise InputError("--debug-texture needs --assets-dir")
    jobs = []
    for img in images:
        w, h = _image_size(img)
        if pjob.out is not None:
            out, kitti, viz, assets = (Path(pjob.out), pjob.kitti and Path(pjob.kitti), pjob.viz and Path(pjob.viz),
                                       pjob.assets_dir and Path(pjob.assets_dir))
        else:
            out = Path(pjob.out_dir) / f"{img.stem}.json"
            kitti = pjob.kitti and Path(pjob.kitti) / f"{img.stem}.txt"
            viz = pjob.viz and Path(pjob.viz) / f"{img.stem}.png"
            assets = pjob.assets_dir and Path(pjob.assets_dir) / img.stem
        jobs.append(Job(img, w, h, intrinsics_for(img, pjob.intrinsics), out, kitti or None, viz or None,
                        assets or None))
    if pjob.out_dir is not None:
        for opt, folder in (("--out-dir", pjob.out_dir), ("--kitti", pjob.kitti), ("--viz", pjob.viz)):
            if folder and Path(folder).exists() and not Path(folder).is_dir():
                raise InputError(f"with --out-dir, {opt} names a folder; {folder} is a file")
    # An output on an input (--viz into the image folder, --kitti into the calib folder) would destroy
    # it, with --overwrite silently.
    inputs = {j.image.resolve(): f"input image {j.image}" for j in jobs}
    inputs.update({j.intrinsics.resolve(): f"intrinsics file {j.intrinsics}" for j in jobs if j.intrinsics})
    for j in jobs:
        check_distinct_outputs({"--out": j.out, "--kitti": j.kitti, "--viz": j.viz})
        if j.viz is not None and j.viz.suffix.lower() != ".png":
            raise InputError(f"--viz {j.viz}: the overlay is written as PNG; give a file name ending in .png")
        for opt, path in (("--out", j.out), ("--kitti", j.kitti), ("--viz", j.viz)):
            what = path is not None and inputs.get(path.resolve())
            if what:
                raise InputError(f"{opt} {path} is the {what}; write the results elsewhere")
        for path in (j.out, j.kitti, j.viz):
            if path is not None:
                check_output_file(path, overwrite=pjob.overwrite)
        if j.assets is not None:
            check_output_dir(j.assets)
    return jobs


def camera_of(job: Job, fov: float | None, cache: dict):
    """(intrinsics, assumed) of a job; files are read once per (file, image size)."""
    from core.frames import resolve_intrinsics

    key = (job.intrinsics, job.width, job.height)
    if key not in cache:
        cache[key] = resolve_intrinsics(job.width, job.height, job.intrinsics, fov)
    return cache[key]


def is_kitti_calib(path: Path | None) -> bool:
    return path is not None and path.suffix.lower() == ".txt"


def run(pjob: PerceiveJob) -> int:
    """Perceive the images of ``pjob`` (inputs and outputs) with ``pjob.config``; ``pjob.camera``: the
    camera over the road (its None values estimated per image, or KITTI's rig for a KITTI calib), None
    for no ground prior."""
    cfg, camera = pjob.config, pjob.camera
    t_start = time.perf_counter()
    jobs = plan_jobs(pjob)
    cams: dict = {}
    for j in jobs:  # every intrinsics file is read (and checked) before any model loads
        camera_of(j, pjob.fov, cams)
    if any(assumed for _, assumed in cams.values()):
        hfov = next(cam.hfov_deg for cam, assumed in cams.values() if assumed)
        log.warning("no --intrinsics or --fov given: assumed a %.0f degree horizontal field of view", hfov)

    with loading_models():
        from perceive.pipeline import Perceiver

        perceiver = Perceiver(cfg, labels=pjob.labels)
    log.info("models loaded in %.1f s after start", time.perf_counter() - t_start)
    # Folders are made only now, so a bad weights file (the last check) leaves nothing behind.
    for d in {j.out.parent for j in jobs} | {p.parent for j in jobs for p in (j.kitti, j.viz) if p}:
        ensure_dir(d)
    frame_s, n_vehicles, done = [], 0, 0
    for j in jobs:
        t0 = time.perf_counter()
        n = perceive_one(perceiver, j, cams, pjob, camera)
        if n is None:
            continue
        frame_s.append(time.perf_counter() - t0)
        n_vehicles += n
        done += 1
        if done == 1:
            log.info("first image done %.1f s after start", time.perf_counter() - t_start)
    if len(jobs) > 1:
        log.info("%d of %d images, %d vehicles; %.2f s per image (median), %.1f s in all", done, len(jobs),
                 n_vehicles, statistics.median(frame_s) if frame_s else 0.0, time.perf_counter() - t_start)
    if done == 0:
        raise InputError("no image could be decoded")
    return 0


def camera_ground(perceiver, frame, dense, job: Job, camera: CameraConfig | None):
    """The ground plane for the fit of one image and a JSON record of where its height came from.

    No camera: no ground prior (``--camera-height 0``); a given one is used as given; with nothing given
    a KITTI calib means KITTI's rig; otherwise what is not given of the camera's height, pitch and roll
    is estimated from the image's vehicles fitted without the ground prior (as permo-capture does over
    its first frames), and the 1.65 m fallback is said loudly."""
    from core.road import ground_plane, pitch_words
    from perceive.fitting.ground import estimate_ground, observations_from_fits

    if camera is None:
        return None, {"height_m": None, "height_source": "none (--camera-height 0)"}
    if not camera.estimated:
        return camera.plane(), {"height_m": camera.height_m, "pitch_deg": math.degrees(camera.pitch_rad),
                                "height_source": "given"}
    if camera.height_m is None and camera.pitch_rad is None and is_kitti_calib(job.intrinsics):
        return (ground_plane(KITTI_CAMERA_HEIGHT_M),
                {"height_m": KITTI_CAMERA_HEIGHT_M, "pitch_deg": 0.0, "height_source": "KITTI rig (calib file)"})
    res = perceiver.fit_dense(frame, dense, ground=None, texture=False)
    obs = observations_from_fits([v.fit for v in res.perception.vehicles], frame.index, camera=frame.camera)
    est = estimate_ground(obs, camera.height_m, camera.pitch_rad, camera.roll_rad)
    lo, hi = PLAUSIBLE_HEIGHT_M
    if est is not None and lo <= est.height_m <= hi:
        # One image has few vehicles: the bootstrap spread is usually well above permo-capture's 0.1 m.
        say = log.info if est.height_std_m <= UNCERTAIN_HEIGHT_STD_M else log.warning
        say("%s: camera height estimated from %d vehicles: %.2f +- %.2f m, %s%s", job.image.name, est.vehicles,
            est.height_m, est.height_std_m, pitch_words(est.pitch_rad, est.pitch_std_rad),
            "" if say is log.info else "; uncertain: pass --camera-height if it is known")
        return est.plane(), {"height_m": est.height_m, "pitch_deg": math.degrees(est.pitch_rad),
                             "roll_deg": math.degrees(est.roll_rad), "height_source": "estimated",
                             "estimate": est.as_dict()}
    why = (f"only {len(obs)} usable vehicles" if est is None else f"the estimate ({est.height_m:.2f} m) is implausible")
    log.warning("%s: cannot estimate the camera height (%s); ASSUMED %.2f m and level: pass --camera-height",
                job.image.name, why, KITTI_CAMERA_HEIGHT_M)
    return ground_plane(KITTI_CAMERA_HEIGHT_M), {"height_m": KITTI_CAMERA_HEIGHT_M, "pitch_deg": 0.0,
                                                "height_source": "assumed", "why": why}


def perceive_one(perceiver, job: Job, cams: dict, pjob: PerceiveJob, camera: CameraConfig | None) -> int | None:
    """Perceive one image and write its outputs; the number of vehicles, or None when it cannot be read."""
    from core.camera import load_kitti_calib
    from core.frames import _read_image_rgb, iter_frames

    cam, assumed = camera_of(job, pjob.fov, cams)
    rgb = _read_image_rgb(job.image)
    if rgb is None:
        log.warning("image %s cannot be decoded; skipped", job.image)
        return None
    frame = next(iter(iter_frames([(0, 0.0, rgb)], cam)), None)
    if frame is None:
        log.warning("image %s is not %dx%d like its header; skipped", job.image, cam.width, cam.height)
        return None
    dense, times = perceiver.detect_dense(frame, frame_id=job.image.stem)
    plane, ground_info = camera_ground(perceiver, frame, dense, job, camera)
    res = perceiver.fit_dense(frame, dense, ground=plane, times=times)
    offset = np.zeros(3)
    if is_kitti_calib(job.intrinsics):
        # KITTI labels live in the rectified camera-0 frame; our camera frame is camera 2's.
        offset = load_kitti_calib(job.intrinsics).t_cam2_from_rect
    vehicles = [vehicle_json(tv.fit, d, offset, cam) for tv, d in zip(res.perception.vehicles, res.dense)]
    out = {"image": str(job.image),
           "camera": {"fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy, "width": cam.width,
                      "height": cam.height, "assumed": assumed, **ground_info},
           "timings_ms": res.timings_ms, "vehicles": vehicles}
    write_text_atomic(job.out, json.dumps(out, indent=2) + "\n")
    if job.kitti:
        write_text_atomic(job.kitti, "".join(v["kitti"] + "\n" for v in vehicles))
    if job.viz:
        from perceive.viz import overlay, write_png

        write_png(job.viz, overlay(np.asarray(frame.image), res.dense, res.perception.vehicles, cam, legend=True))
    if job.assets and perceiver.makes_textures:
        write_textures(job, frame, cam, res, pjob.debug_texture, perceiver.model.template)
    log.info("%s: %d vehicles reconstructed (%s)", job.image.name, len(vehicles),
             ", ".join(f"{k} {v:.0f} ms" for k, v in res.timings_ms.items()))
    return len(vehicles)


def write_textures(job: Job, frame, cam, res, debug_texture: bool, template) -> None:
    """The texture atlases of ``res``'s vehicles into ``job.assets`` (``template``: the vehicle model's
    template of the fits), with the stage figure where ``debug_texture``."""
    from perceive.dense_maps import instance_map_from_dense
    from perceive.texture import TextureConfig, texture_vehicles, write_texture_outputs

    ensure_dir(job.assets)
    fits = [tv.fit for tv in res.perception.vehicles]
    stages: list = []
    if debug_texture and fits:
        # Recomputed with the intermediate stages kept (debug only: the pipeline keeps just the result).
        texture_vehicles(np.asarray(frame.image), cam, fits, template, instance_map=instance_map_from_dense(list(res.dense), cam),
                         config=TextureConfig(keep_stages=True), stages_out=stages)
    for i, tv in enumerate(res.perception.vehicles):
        if tv.texture is not None:
            write_texture_outputs(job.assets, i, tv.texture, debug_stages=stages[i] if stages else None, fit=tv.fit)


def vehicle_json(fit, dense, offset: np.ndarray, cam) -> dict:
    """The JSON record of one fitted vehicle seen by camera ``cam`` (``CameraIntrinsics``): the visible
    box, and the amodal box (the fitted mesh's projection, beyond the image border for a vehicle cut by
    it; None when the mesh reaches behind the camera) with the share of it outside the image."""
    from core.geometry import quat_from_matrix
    from core.types import VEHICLE_TYPES
    from perceive.fitting.boxes import amodal_box, truncation

    T = fit.T_cam_from_vehicle
    fy = cam.fy
    full = amodal_box(fit, cam)
    trunc = None if full is None else truncation(full, (cam.width, cam.height))
    return {"box_xyxy": [float(v) for v in fit.detection.box_xyxy], "score": float(fit.detection.score),
            "box_amodal_xyxy": None if full is None else [float(v) for v in full], "truncation": trunc,
            "detector_label": fit.detection.label, "type": fit.vehicle_type, "class": fit_class(fit, fy),
            "type_probs": {name: float(p) for name, p in zip(VEHICLE_TYPES, dense.type_probs)},
            "translation_cam": [float(v) for v in T[:3, 3]],
            "quaternion_xyzw_cam": [float(v) for v in quat_from_matrix(T[:3, :3])],
            "dimensions_lwh": [float(v) for v in fit.dimensions_lwh],
            "shape_coeffs": [float(v) for v in fit.shape_coeffs], "confidence": fit.confidence,
            "residuals": {} if fit.residuals is None else fit.residuals.as_dict(),
            "mask_cells": int(dense.mask.sum()), "kitti": kitti_line(fit, offset, fy, trunc)}


def fit_class(fit, fy: float) -> str:
    """The vehicle class of one fit (:func:`core.vehicle_class.reconstructed_class`): its body type and
    size; where the detector also says truck or bus, the size is at least as tall as its box at its
    depth (a truck fitted with a car template stays as tall as the image shows it). Not otherwise: far
    away the fitted depth is uncertain, and on the KITTI frames a 23-px hatchback placed at 82 m came
    out 2.6 m tall by its box. ``fy``: the camera's focal length, pixels."""
    b = fit.detection.box_xyxy
    dims = np.asarray(fit.dimensions_lwh, np.float64).copy()
    if fit.detection.label in ("truck", "bus"):
        h_img = apparent_height_m(float(b[3] - b[1]), float(fit.T_cam_from_vehicle[2, 3]), fy)
        if np.isfinite(h_img):
            dims[2] = max(dims[2], h_img)
    return reconstructed_class(fit.vehicle_type, dims, fit.detection.label)


def kitti_line(fit, offset: np.ndarray, fy: float, truncation: float | None = None) -> str:
    """A KITTI label line (type trunc occ alpha x1 y1 x2 y2 h w l x y z ry score) for one fit; the
    type is the KITTI class of :func:`fit_class` (``fy``: focal length, pixels), trunc the given share
    of the amodal box outside the image (-1 when not given)."""
    from core.geometry import T_cam_from_vehicle_to_kitti

    loc, ry = T_cam_from_vehicle_to_kitti(fit.T_cam_from_vehicle)
    loc = loc - offset
    alpha = ry - np.arctan2(loc[0], loc[2])
    alpha = (alpha + np.pi) % (2 * np.pi) - np.pi
    L, W, H = (float(v) for v in fit.dimensions_lwh)
    x1, y1, x2, y2 = (float(v) for v in fit.detection.box_xyxy)
    kt = KITTI_CLASS[fit_class(fit, fy)]
    tr = "-1" if truncation is None else f"{truncation:.2f}"
    return (f"{kt} {tr} -1 {alpha:.2f} {x1:.2f} {y1:.2f} {x2:.2f} {y2:.2f} {H:.2f} {W:.2f} {L:.2f} "
            f"{loc[0]:.2f} {loc[1]:.2f} {loc[2]:.2f} {ry:.2f} {fit.confidence:.4f}")
