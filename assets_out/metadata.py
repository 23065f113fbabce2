"""Per-vehicle asset metadata, one JSON-serialisable dict written into every asset format.

The same dict goes into the glTF node's ``extras``, the USD root prim's ``customData['permo']`` and
the scene files, so a tool can read a vehicle's type, size and provenance from any of them.
"""

from __future__ import annotations

import numpy as np

from core.types import PART_NAMES, Track
from core.vehicle_class import body_type_class

METADATA_VERSION = 1


def asset_name(track: Track) -> str:
    """Stable file and prim name of a track's asset (``track_<id>``): a valid USD identifier."""
    return f"track_{int(track.track_id)}"


def own_vehicle_class(vehicle_type: str, cls: str | None) -> str | None:
    """``Track.vehicle_class`` of a vehicle read back from a file: None where ``cls`` is the one its
    body type implies (or absent: files written before classes), else ``cls``."""
    return None if cls is None or cls == body_type_class(vehicle_type) else cls


def vehicle_class(track: Track) -> str:
    """The track's class in :data:`~core.types.VEHICLE_CLASSES`: its own ``vehicle_class`` when set
    (trucks and buses), otherwise from the body type (``van`` -> van, the other types -> car)."""
    if track.vehicle_class is not None:
        return track.vehicle_class
    return body_type_class(track.vehicle_type)


def asset_metadata(track: Track) -> dict:
    """Type, dimensions (m), confidence, motion model ('static' | 'moving') and source frames of one
    track's vehicle asset.

    ``source_frames`` are the frame indices where a detection was associated (the observations the
    shape and texture were fused from); ``frame_range`` spans all states, predicted ones included.
    """
    mesh = track.mesh
    parts_present = sorted({int(p) for p in np.unique(mesh.face_part)})
    meta = {
        "metadata_version": METADATA_VERSION,
        "track_id": int(track.track_id),
        "vehicle_type": track.vehicle_type,
        "vehicle_class": vehicle_class(track),
        "template": track.template,
        "dimensions_lwh_m": [round(float(d), 6) for d in track.dimensions_lwh],
        "confidence": round(float(track.confidence), 6),
        "motion": track.motion,
        "source_frames": [int(f) for f in track.frame_indices[track.observed]],
        "frame_range": [int(track.frame_indices[0]), int(track.frame_indices[-1])] if len(track.frame_indices) else [],
        "shape_coeffs": [round(float(s), 6) for s in track.shape_coeffs],
        "parts": [PART_NAMES[p] for p in parts_present],
        "num_vertices": len(mesh.vertices),
        "num_faces": len(mesh.faces),
        "textured": track.texture is not None,
    }
    if track.texture is not None:
        meta["texture_observed_fraction"] = round(float(np.mean(track.texture.confidence > 0)), 6)
    return meta
