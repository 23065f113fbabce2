"""All tracks of a scene as KITTI tracking-format text (one sequence), for standard evaluators.

The row format and the Track -> row conversion live in :mod:`perceive.formats.kitti_tracking` (shared
with the tracking metrics, so the file the exporter writes is exactly what the evaluators read);
this module only applies it to a :class:`core.types.TrafficScene`: its camera poses per frame,
its intrinsics for the 2D boxes, and the export's no-clobber rule. One line per track state in
view, sorted by frame then track id::

    frame track_id type truncated occluded alpha x1 y1 x2 y2 h w l x y z rotation_y score
"""

from __future__ import annotations

import os
from pathlib import Path

from core.fsio import check_output_file
from core.types import TrafficScene
from perceive.formats.kitti_tracking import (
    KittiTrackingRow,
    read_kitti_tracking,
    tracks_to_rows,
    write_kitti_tracking,
)

__all__ = ["KittiTrackingRow", "kitti_rows", "read_kitti_tracking", "write_scene_kitti_tracking"]


def kitti_rows(scene: TrafficScene) -> list[KittiTrackingRow]:
    """Rows of every track state in front of the camera, by frame then track id (score = confidence)."""
    poses = {int(f): T for f, T in zip(scene.frame_indices, scene.T_world_from_cam)}
    rows = tracks_to_rows(scene.tracks, poses, scene.camera, with_score=True)
    return sorted(rows, key=lambda r: (r.frame, r.track_id))


def write_scene_kitti_tracking(scene: TrafficScene, out_path: str | os.PathLike, overwrite: bool = False) -> Path:
    """Write the scene's tracks as one KITTI tracking sequence file (.txt), atomically."""
    out = check_output_file(out_path, overwrite=overwrite)
    return write_kitti_tracking(out, kitti_rows(scene))
