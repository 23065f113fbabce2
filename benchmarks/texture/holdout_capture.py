"""Held-out-view texture metric on a real clip: the poses and shapes of a capture
(``scene.permo.json``) and the frames of the video it was captured from.

No instance masks are stored with a capture, so a frame's instance map is the silhouettes of the
captured vehicles rendered with the captured camera (``scenes.preview.render_instances``): a pose
error then counts against the texture, as it does for a viewer of the asset over the video.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from benchmarks.texture.holdout import TrackView, holdout_track, summarise_tracks
from core.errors import InputError
from core.frames import FrameReader, iter_frames
from core.log import progress
from core.types import VehicleFit


def _fits(posed: list) -> tuple[VehicleFit, ...]:
    return tuple(VehicleFit(T_cam_from_vehicle=T, shape_coeffs=t.shape_coeffs, dimensions_lwh=t.dimensions_lwh,
                            vehicle_type=t.vehicle_type, mesh=t.mesh, confidence=max(float(t.confidence), 1e-3))
                 for t, T in posed)


def capture_views(capture: str | Path) -> tuple[dict[int, list[TrackView]], str]:
    """Per track id, its views (frames where a detection was associated), and the video's path."""
    from scenes.capture_file import read_capture_file, source_from_file
    from scenes.preview import posed_vehicles, render_instances

    capture = Path(capture)
    scene = read_capture_file(capture)
    video = source_from_file(scene.source, capture.parent)
    if not Path(video).exists():
        raise InputError(f"the video {scene.source!r} that {capture} was captured from is not found")
    pos = {int(f): i for i, f in enumerate(scene.frame_indices)}
    views: dict[int, list[TrackView]] = {}
    frames = iter_frames(FrameReader(video, int(scene.frame_indices[0])), scene.camera)
    for fr in progress(frames, desc="frames", unit="frame"):
        if fr.index > scene.frame_indices[-1]:
            break
        if fr.index not in pos:
            continue
        posed = posed_vehicles(scene, pos[fr.index])
        if not posed:
            continue
        inst = render_instances(posed, fr.camera)
        fits = _fits(posed)
        for k, (t, _) in enumerate(posed):
            j = int(np.searchsorted(t.frame_indices, fr.index))
            if t.observed[j]:
                views.setdefault(t.track_id, []).append(TrackView(fr.image, fr.camera, fits, k, inst))
    return views, video


def evaluate_capture_holdout(capture: str | Path, model, frames: int = 8, texture_fn=None, config=None,
                             relit: bool = False) -> dict:
    """Held-out-view PSNR/SSIM of every track of a capture seen in at least 2 frames; up to ``frames``
    views per track, evenly spread."""
    views, video = capture_views(capture)
    rows = []
    for tid in progress(sorted(views), total=len(views), desc="held-out views", unit="track"):
        v = views[tid]
        if len(v) < 2:
            continue
        sel = np.unique(np.round(np.linspace(0, len(v) - 1, min(frames, len(v)))).astype(int))
        r = holdout_track([v[j] for j in sel], model.template, texture_fn, config, relit=relit)
        if r is not None:
            r.pop("atlas")
            rows.append({"track_id": int(tid), **r})
    return {"capture": str(capture), "video": video, "frames_per_track_max": frames, **summarise_tracks(rows),
            "per_track": rows}
