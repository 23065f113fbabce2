"""``permo eval lanes``: the lane width and lane counts measured from the video (:mod:`perceive.lanes`)
against the road of ``permo synth video`` clips, with their true camera poses and the labels' boxes.

Per clip: every frame's road plane from its true pose, the vehicles' visible boxes masked; the
estimate's width against the road's ``lane_width``, the lanes seen left and right of the camera's
lane against the road's (ego lane from the camera's lateral position; lanes farther than the grid
reaches or hidden all clip long are not seen, so a count may fall short of the truth).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from core.errors import InputError
from core.types import CameraIntrinsics, LaneEstimate


@dataclass(frozen=True)
class EvalLanesJob:
    """``permo eval lanes``: the clips and where to draw the bird's-eye picture."""

    clip: tuple[str, ...]
    """``permo synth video`` folders (labels/ with the road and the camera poses)."""
    picture: str | None = None
    """PNG of the first clip's middle frame warped to the bird's-eye grid, ridges and lines drawn."""


def _frame(clip: Path, label: Path):
    """(image RGB, camera, T_world_from_cam, visible boxes, road dict) of one labelled frame."""
    d = json.loads(label.read_text())
    c = d["camera"]
    cam = CameraIntrinsics(fx=c["fx"], fy=c["fy"], cx=c["cx"], cy=c["cy"], width=c["width"], height=c["height"])
    img = cv2.imread(str(clip / "image_2" / f"{label.stem}.png"))
    if img is None:
        raise InputError(f"{clip}: no image for {label.name}")
    boxes = [v["box2d_visible_xyxy"] for v in d["vehicles"] if v.get("visible_px", 0) > 0]
    return img[..., ::-1], cam, np.asarray(d["T_world_from_cam"], np.float64), boxes, d["road"]


def true_lanes(road: dict, camera_y: float) -> tuple[int | None, int | None]:
    """(lanes left, lanes right) of the camera's lane on a synthetic road (its main road along +X,
    ego lanes at y < 0), None where the camera is in none of its lanes."""
    k = int(np.floor(-camera_y / road["lane_width"]))
    if not 0 <= k < road["lanes_ego"]:
        return None, None
    return k + road["lanes_oncoming"], road["lanes_ego"] - 1 - k


def picture(image: np.ndarray, cam: CameraIntrinsics, plane, boxes, est: LaneEstimate | None) -> np.ndarray:
    """(R, C, 3) RGB bird's-eye picture, far rows at the top and the camera's left on the left: the
    road grey, cells off the road dark blue, ridge cells red, the estimate's lines green."""
    from perceive.lanes import birdseye, ridge_cells

    bev = birdseye(image, cam, plane, boxes)
    cells = ridge_cells(bev)
    g = np.clip(bev.grey, 0, 255).astype(np.uint8)
    rgb = np.stack([g, g, g], axis=-1)
    rgb[~bev.valid] = (20, 20, 90)
    rgb[cells] = (255, 40, 40)
    if est is not None:
        for t in est.line_offsets_m:
            j = int(np.argmin(np.abs(bev.t - t)))
            rgb[::4, max(0, j - 1):j + 2] = (40, 255, 40)
    return np.repeat(rgb[::-1, ::-1], 2, axis=0)  # rows of 0.25 m at twice the 0.05 m columns' pixels


def evaluate_clip(clip: str | Path) -> tuple[dict, LaneEstimate | None]:
    """The lanes of one clip against its road: (report, estimate)."""
    from core.road import ground_plane_from_pose
    from perceive.lanes import LaneAccumulator

    clip = Path(clip)
    labels = sorted((clip / "labels").glob("*.json"))
    if not labels:
        raise InputError(f"{clip} is not a synthetic clip (no labels/*.json)")
    acc = LaneAccumulator()
    for label in labels:
        image, cam, T, boxes, road = _frame(clip, label)
        acc.add(image, cam, ground_plane_from_pose(T), boxes)
    est = acc.estimate()
    first_T = _frame(clip, labels[0])[2]
    left, right = true_lanes(road, float(first_T[1, 3]))
    rep = {"clip": str(clip), "frames": len(labels), "true_width_m": road["lane_width"],
           "true_lanes_left": left, "true_lanes_right": right, "found": est is not None}
    if est is not None:
        rep.update(width_m=est.width_m, width_error_m=est.width_m - road["lane_width"], lanes_left=est.lanes_left,
                   lanes_right=est.lanes_right, lines_m=[round(float(t), 3) for t in est.line_offsets_m],
                   frames_with_lines=est.frames_with_lines, confidence=est.confidence)
    return rep, est


def capture_lane_score(clip: str | Path, scene) -> dict:
    """The lanes a capture of a synthetic clip measured (``scene.lanes``, through the capture's own
    camera estimate) against the clip's road: ``permo eval capture``'s ``lanes``."""
    from scenes.road_network import lane_choice

    labels = sorted(Path(clip, "labels").glob("*.json"))
    if not labels:
        return {}
    d = json.loads(labels[0].read_text())
    left, right = true_lanes(d["road"], float(np.asarray(d["T_world_from_cam"])[1, 3]))
    est = scene.lanes
    rep = {"true_width_m": d["road"]["lane_width"], "true_lanes_left": left, "true_lanes_right": right,
           "road": lane_choice(scene)["source"], "found": est is not None}
    if est is not None:
        rep.update(width_m=est.width_m, width_error_m=est.width_m - d["road"]["lane_width"],
                   lanes_left=est.lanes_left, lanes_right=est.lanes_right, confidence=est.confidence)
    return rep


def run(job: EvalLanesJob) -> dict:
    """Every clip's report and the mean absolute width error over the clips with an estimate."""
    from core.fsio import check_output_file, write_bytes_atomic
    from core.road import ground_plane_from_pose

    out = check_output_file(job.picture) if job.picture else None
    if out is not None and out.suffix.lower() != ".png":
        raise InputError(f"--picture {out}: give a .png file name")
    for clip in job.clip:
        if not sorted(Path(clip, "labels").glob("*.json")):
            raise InputError(f"{clip} is not a synthetic clip (no labels/*.json)")
    reports = []
    for i, clip in enumerate(job.clip):
        rep, est = evaluate_clip(clip)
        reports.append(rep)
        if i == 0 and out is not None:
            labels = sorted((Path(clip) / "labels").glob("*.json"))
            image, cam, T, boxes, _ = _frame(Path(clip), labels[len(labels) // 2])
            _, png = cv2.imencode(".png", picture(image, cam, ground_plane_from_pose(T), boxes, est)[..., ::-1])
            write_bytes_atomic(out, png.tobytes())
    errs = [abs(r["width_error_m"]) for r in reports if r["found"]]
    counts = [r for r in reports if r["found"] and r["true_lanes_left"] is not None]
    return {"clips": reports, "found": len(errs), "mean_abs_width_error_m": float(np.mean(errs)) if errs else None,
            "lane_counts_right": sum(r["lanes_left"] == r["true_lanes_left"] and r["lanes_right"] == r["true_lanes_right"]
                                     for r in counts)}


def format_report(rep: dict, job: EvalLanesJob | None = None) -> str:
    """One line per clip, then the summary."""
    lines = []
    for r in rep["clips"]:
        truth = (f"true {r['true_width_m']:.3f} m, lanes {r['true_lanes_left']} left / {r['true_lanes_right']} right")
        lines.append(f"{r['clip']}: " + (f"{r['width_m']:.3f} m (error {r['width_error_m']:+.3f}), lanes seen "
                                         f"{r['lanes_left']} left / {r['lanes_right']} right, confidence "
                                         f"{r['confidence']:.2f}; {truth}" if r["found"] else f"no lane lines found; {truth}"))
    mean = rep["mean_abs_width_error_m"]
    lines.append(f"lanes found in {rep['found']} of {len(rep['clips'])} clips; mean |width error| "
                 f"{'n/a' if mean is None else f'{mean:.3f} m'}; lane counts right in {rep['lane_counts_right']}")
    return "\n".join(lines)
