"""Which evidence belongs to which track: the tracker's association, read from its records."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from core.types import VehicleEvidence
from tracking.tracker import TrackRecord


def evidence_by_track(records: Sequence[TrackRecord], frame_evidence: Mapping[int, Sequence[VehicleEvidence]]
                      ) -> dict[int, tuple[VehicleEvidence, ...]]:
    """Track ID -> the evidence of its observed frames, in frame order.

    ``records``: the confirmed (and re-identified, :func:`tracking.reid.stitch`) records the tracks
    were finalized from; ``frame_evidence``: frame index -> one entry per observation of that frame, in
    the order given to the tracker (an observation's ``payload`` indexes it, as
    :func:`tracking.types.observations_from_perception` sets it)."""
    out: dict[int, tuple[VehicleEvidence, ...]] = {}
    for r in records:
        ev = []
        for step in r.history:
            o = step.observation
            if o is None or o.payload is None:
                continue
            frame = frame_evidence.get(step.frame_index, ())
            if 0 <= o.payload < len(frame):
                ev.append(frame[o.payload])
        out[r.track_id] = tuple(ev)
    return out
