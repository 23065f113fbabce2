"""Finished tracks leave the capture's working memory as soon as they are done, so that memory stays
flat on a long video however many vehicles come and go.

A track is done once it has ended and its re-identification is settled
(:func:`tracking.reid.settled_groups`): then it is finalized (:func:`tracking.finalize.finalize_records`),
refitted over its frames (the track-level refit), given its texture from its best views, and only
the frozen :class:`core.types.Track` is kept; the tracker's record of it (its filter history and
observations), the refit's evidence of the frames no track needs any more and its kept views are
dropped. The tracks still open at the end go through the same steps then. A group is finalized as
the whole stream's finalize would have done it, so the tracks are those of finalizing everything at
the end (docs/design.md#where-finished-tracks-go).
"""

from __future__ import annotations

import time
from collections.abc import Callable

from core.types import Track
from tracking.tracker import Tracker, TrackRecord


class FinishedTracks:
    """The finished tracks of one capture, and the work done when a track finishes.

    ``evidence``: the refit's frame index -> per-vehicle evidence (pruned here; None: no refit);
    ``texture``: the best-views texture stage (:class:`scenes.capture_stages.TextureStage`) or None."""

    def __init__(self, tracker: Tracker, mesh_fn: Callable, texture_fuser, evidence: dict | None = None,
                 refit_config=None, texture=None) -> None:
        self.tracker, self.mesh_fn, self.texture_fuser = tracker, mesh_fn, texture_fuser
        self.evidence, self.refit_config, self.texture = evidence, refit_config, texture
        self.tracks: list[Track] = []
        """Finished tracks so far, in the order they finished."""
        self.refit_ms = 0.0
        self.texture_ms = 0.0
        """Milliseconds spent so far on the refit and on the textures of finished tracks."""
        self.released = 0
        """Tracker records dropped so far."""

    def collect(self, time_s: float) -> None:
        """After the frame at ``time_s``: finish every track whose re-identification is settled, drop
        it from the tracker and the refit evidence no open track needs."""
        from tracking.reid import settled_groups

        for group in settled_groups(self.tracker.records, time_s, self.tracker.config):
            self.tracks += self._finish(group)
            self.tracker.release(group)
            self.released += len(group)
        if self.evidence is not None:
            # New tracks start after this frame: no open one needs evidence before its own first frame.
            first = min((r.history[0].frame_index for r in self.tracker.records), default=None)
            for f in [f for f in self.evidence if first is None or f < first]:
                del self.evidence[f]

    def close(self) -> tuple[Track, ...]:
        """Every track of the capture (ID order): the finished ones and those still open at the end."""
        self.tracks += self._finish(self.tracker.confirmed)
        return tuple(sorted(self.tracks, key=lambda t: t.track_id))

    def _finish(self, records: list[TrackRecord]) -> tuple[Track, ...]:
        """The tracks of ``records`` (confirmed, ID order, settled), refitted and textured."""
        from tracking.finalize import finalize_records

        tracks = finalize_records(records, self.tracker, self.mesh_fn, self.texture_fuser)
        if self.evidence is not None and self.refit_config is not None:
            from tracking.refit import evidence_by_track, refit_tracks
            from tracking.reid import stitch

            t0 = time.perf_counter()
            joined = stitch(list(records), self.tracker.config)
            tracks = refit_tracks(tracks, evidence_by_track(joined, self.evidence), self.refit_config)
            self.refit_ms += (time.perf_counter() - t0) * 1e3
        if self.texture is not None:
            tracks, ms = self.texture.attach(tracks, records)
            self.texture_ms += ms
        return tracks
