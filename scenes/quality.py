"""Label-free quality figures of a capture: how well the scene explains what perception saw.

No ground truth is needed, so they can be reported for any video. Each frame's confident
detections (score at least ``min_score``) and their dense-network masks are compared with the scene
rendered from the captured camera (:func:`scenes.preview.render_instances`):

``coverage``
    share of confident detections matched (most pairs at 2D IoU at least ``match_iou``, one-to-one) by a scene
    vehicle's projected box (the box of its projected mesh, clipped to the image) in that frame;
``frames_with_vehicle_covered``
    share of the frames with at least one confident detection in which the scene has at least one
    vehicle in view;
``mean_track_length`` / ``mean_observed_length``
    frames per track with a state / with an associated detection;
``tracks_per_frame`` / ``detections_per_frame``
    mean number of scene vehicles in view / of confident detections, per frame;
``reprojection_iou``
    IoU of the union of the rendered silhouettes against the union of the confident detections'
    masks, pooled over all frames (missed and spurious vehicles both lower it);
``reprojection_iou_matched``
    mean mask IoU of each matched detection against its vehicle's visible silhouette;
``detection_chains`` / ``tracks_per_vehicle``
    distinct vehicles seen, counted label-free as chains of confident detections linked frame to
    frame by 2D box IoU (:func:`detection_chains`), and the fragmentation: observed scene tracks over
    those chains (1 where every vehicle seen is one track; above 1 where tracks break).

Missed detections (a car the detector never saw) are invisible to these figures; the supervised
``permo eval capture`` on synthetic clips is the check of that.

Definitions: docs/design.md#label-free-capture-quality.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.geometry import box_iou
from core.types import CameraIntrinsics, DenseCorrespondence, TrafficScene


@dataclass(frozen=True, slots=True)
class PackedMask:
    """A bool mask kept at one bit a cell: a capture holds every frame's masks until its end."""

    bits: np.ndarray
    """np.packbits of the row-major flattened mask, uint8."""
    shape: tuple[int, int]
    """(h, w) of the mask."""

    def unpack(self) -> np.ndarray:
        """The (h, w) bool mask."""
        h, w = self.shape
        return np.unpackbits(self.bits, count=h * w).reshape(h, w).astype(bool)


def pack_mask(mask: np.ndarray) -> PackedMask:
    """The :class:`PackedMask` of an (h, w) bool mask."""
    m = np.asarray(mask, bool)
    return PackedMask(np.packbits(m.ravel()), (int(m.shape[0]), int(m.shape[1])))


@dataclass(frozen=True)
class FrameDetections:
    """What quality needs of one frame's detections (their dense maps dropped, to stay small)."""

    frame_index: int
    """Frame.index."""
    boxes: np.ndarray
    """(D, 4) float32 detection boxes (x1, y1, x2, y2), image pixels."""
    scores: np.ndarray
    """(D,) float32 detection scores."""
    regions: np.ndarray
    """(D, 4) float32 image regions the masks cover (DenseCorrespondence.box_xyxy)."""
    masks: tuple[PackedMask, ...]
    """D (h, w) instance masks over their regions (:func:`pack_mask`)."""


def frame_detections(frame_index: int, dense: list[DenseCorrespondence], min_score: float = 0.5) -> FrameDetections:
    """The confident detections of a frame, from its dense results."""
    keep = [d for d in dense if d.detection.score >= min_score]
    return FrameDetections(
        frame_index=int(frame_index),
        boxes=np.asarray([d.detection.box_xyxy for d in keep], np.float32).reshape(-1, 4),
        scores=np.asarray([d.detection.score for d in keep], np.float32),
        regions=np.asarray([d.box_xyxy for d in keep], np.float32).reshape(-1, 4),
        masks=tuple(pack_mask(d.mask) for d in keep))


class _Region:
    """Duck-typed for DenseCorrespondence.image_cells (box_xyxy + mask), so the masks land on the
    image pixels exactly as everywhere else in the project."""

    def __init__(self, box, mask):
        self.box_xyxy, self.mask = box, mask


def paint_mask(region: np.ndarray, mask: np.ndarray, cam: CameraIntrinsics) -> np.ndarray:
    """(H, W) bool image of a mask given over ``region``."""
    out = np.zeros((cam.height, cam.width), bool)
    cells = DenseCorrespondence.image_cells(_Region(region, mask), cam.height, cam.width)
    if cells is not None:
        rs, cs, rows, cols = cells
        out[rs, cs] = mask[rows[:, None], cols[None, :]]
    return out


def projected_box(mesh, T_cam_from_vehicle: np.ndarray, cam: CameraIntrinsics, near: float = 0.1):
    """(4,) box of the mesh's projected vertices in front of the camera, clipped to the image; None
    when nothing of it is in view."""
    v = np.asarray(mesh.vertices, np.float64) @ T_cam_from_vehicle[:3, :3].T + T_cam_from_vehicle[:3, 3]
    v = v[v[:, 2] > near]
    if len(v) == 0:
        return None
    u = cam.fx * v[:, 0] / v[:, 2] + cam.cx
    w = cam.fy * v[:, 1] / v[:, 2] + cam.cy
    box = np.array([max(u.min(), 0.0), max(w.min(), 0.0), min(u.max(), cam.width - 1.0), min(w.max(), cam.height - 1.0)])
    return box if box[2] > box[0] and box[3] > box[1] else None


def detection_chains(detections: list[FrameDetections], link_iou: float = 0.3, max_gap: int = 2,
                     min_length: int = 3) -> int:
    """Distinct vehicles the confident detections show: chains linking a detection to the chain whose
    last box (at most ``max_gap`` frames of the list back) it overlaps most, one-to-one at box IoU at
    least ``link_iou``; chains of fewer than ``min_length`` detections (what the tracker would not
    confirm) do not count. Frames are taken in the list's order (one entry per captured frame).
    A vehicle that moves more than its own size between frames (a very low frame rate) breaks into
    several chains, which lowers the fragmentation measured against it."""
    from scenes.scene_math import gated_matches

    chains: list[list] = []  # [position of the last frame, last box, length]
    for pos, d in enumerate(detections):
        live = [c for c in chains if pos - c[0] <= max_gap + 1]
        taken = set()
        if live and len(d.boxes):
            iou = box_iou(np.stack([c[1] for c in live]), d.boxes)
            for r, k in gated_matches(-iou, iou >= link_iou):
                live[r][0], live[r][1] = pos, d.boxes[k]
                live[r][2] += 1
                taken.add(k)
        chains += [[pos, d.boxes[k], 1] for k in range(len(d.boxes)) if k not in taken]
    return sum(c[2] >= min_length for c in chains)


def quality_figures(scene: TrafficScene, detections: list[FrameDetections], cam: CameraIntrinsics,
                    match_iou: float = 0.5, min_score: float = 0.5) -> dict:
    """The figures of the module docstring (fractions in [0, 1]; None where undefined); detections
    under ``min_score`` are left out."""
    from scenes.preview import posed_vehicles, render_instances
    from scenes.scene_math import gated_matches

    by_frame = {}
    for d in detections:
        keep = np.flatnonzero(d.scores >= min_score)
        by_frame[d.frame_index] = FrameDetections(d.frame_index, d.boxes[keep], d.scores[keep], d.regions[keep],
                                                  tuple(d.masks[k] for k in keep))
    n_det = n_matched = n_view = n_view_with = 0
    inter = union = 0
    matched_ious, in_view_counts, det_counts = [], [], []
    for i, f in enumerate(scene.frame_indices):
        posed = posed_vehicles(scene, i)
        boxes = [projected_box(t.mesh, T, cam) for t, T in posed]
        vis = [k for k, b in enumerate(boxes) if b is not None]
        in_view_counts.append(len(vis))
        dets = by_frame.get(int(f))
        nd = 0 if dets is None else len(dets.scores)
        det_counts.append(nd)
        inst = render_instances([posed[k] for k in vis], cam) if (vis or nd) else None
        det_union = np.zeros((cam.height, cam.width), bool)
        det_masks = []
        for k in range(nd):
            m = paint_mask(dets.regions[k], dets.masks[k].unpack(), cam)
            det_masks.append(m)
            det_union |= m
        if inst is not None:
            scene_union = inst > 0
            inter += int((scene_union & det_union).sum())
            union += int((scene_union | det_union).sum())
        if nd == 0:
            continue
        n_det += nd
        n_view += 1
        n_view_with += bool(vis)
        if not vis:
            continue
        iou = box_iou(dets.boxes, np.stack([boxes[k] for k in vis]))
        for r, c in gated_matches(-iou, iou >= match_iou):
            n_matched += 1
            sil = inst == c + 1
            u = int((sil | det_masks[r]).sum())
            matched_ious.append(int((sil & det_masks[r]).sum()) / u if u else 0.0)
    lengths = [len(t.frame_indices) for t in scene.tracks]
    observed = [int(np.sum(t.observed)) for t in scene.tracks]
    return {
        "coverage": n_matched / n_det if n_det else None,
        "confident_detections": n_det,
        "matched_detections": n_matched,
        "frames_with_vehicle_in_view": n_view,
        "frames_with_vehicle_covered": n_view_with / n_view if n_view else None,
        "tracks": len(scene.tracks),
        "mean_track_length": float(np.mean(lengths)) if lengths else 0.0,
        "mean_observed_length": float(np.mean(observed)) if observed else 0.0,
        "tracks_per_frame": float(np.mean(in_view_counts)) if in_view_counts else 0.0,
        "detections_per_frame": float(np.mean(det_counts)) if det_counts else 0.0,
        "reprojection_iou": inter / union if union else None,
        "reprojection_iou_matched": float(np.mean(matched_ious)) if matched_ious else None,
        **_fragmentation(scene, [by_frame.get(int(f), _NONE) for f in scene.frame_indices]),
        "min_score": min_score, "match_iou": match_iou,
    }


_NONE = FrameDetections(-1, np.zeros((0, 4), np.float32), np.zeros(0, np.float32), np.zeros((0, 4), np.float32), ())


def _fragmentation(scene: TrafficScene, detections: list[FrameDetections]) -> dict:
    chains = detection_chains(detections)
    observed = sum(bool(np.any(t.observed)) for t in scene.tracks)
    return {"detection_chains": chains, "tracks_per_vehicle": observed / chains if chains else None}


def format_quality(q: dict) -> str:
    """Lines for the end of a capture run."""
    from tracking.plausibility import format_plausibility

    def f(v, spec=".2f"):
        return "n/a" if v is None else format(v, spec)

    return (f"coverage {f(q['coverage'])} ({q['matched_detections']} of {q['confident_detections']} confident "
            f"detections matched by the scene at IoU {q['match_iou']}); frames with a vehicle in view that have one "
            f"in the scene {f(q['frames_with_vehicle_covered'])}; {q['tracks']} tracks, mean length "
            f"{f(q['mean_track_length'], '.1f')} frames ({f(q['mean_observed_length'], '.1f')} observed); "
            f"{f(q['tracks_per_frame'], '.1f')} scene vehicles and {f(q['detections_per_frame'], '.1f')} confident "
            f"detections per frame; re-projection IoU against the masks {f(q['reprojection_iou'])} "
            f"(matched vehicles {f(q['reprojection_iou_matched'])}); {f(q.get('tracks_per_vehicle'))} tracks per "
            f"vehicle seen ({q.get('detection_chains', 'n/a')} confident-detection chains)"
            + ("" if not q.get("horizon") else
               f"; horizon {q['horizon']['error_px']:+.1f} px from the road's vanishing point "
               f"({q['horizon']['frames']} frames)")
            + ("" if not q.get("plausibility") else "\nplausibility: " + format_plausibility(q["plausibility"])))
