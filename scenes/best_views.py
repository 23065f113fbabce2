"""Texture each track from its best few views instead of from every frame.

Texturing a frame costs two things: sampling the visible texels through the fitted meshes (one
z-buffer per frame, cheap) and completing the atlas (part, symmetric and Poisson prior filling,
about a second per vehicle). Per frame completion is wasted in a video: the track's fused texture is
completed again from the fused visible texels anyway. So capture keeps, per track, the visible texels
of its ``n`` best views only (largest unoccluded, in-image mask area times fit confidence: the
closest, least occluded, least truncated looks), fuses them when the track ends, and completes once.
Memory stays bounded: at most ``n`` texel states per live track; an ended track keeps only its atlas.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from core.log import get_logger
from core.types import CameraIntrinsics, VehicleFit, VehicleTexture

log = get_logger(__name__)


@dataclass
class _View:
    score: float
    frame_index: int
    weight: float
    state: object
    """perceive.texture.complete.TexelState of this view's visible texels."""


@dataclass
class BestViews:
    """Per-key (a tracker record) top-``n`` views; ``texture(key)`` fuses and completes them."""

    n: int
    template: object
    """The vehicle model's template the fits are made with (its atlas layout and prior)."""
    min_gain: float = 1.25
    """Once ``n`` views are kept, a new one must score this much more than the worst kept one: a
    vehicle coming closer grows a little every frame, and without the margin nearly every frame
    would be sampled only to be replaced by the next."""
    textured_views: int = 0
    """Views whose visible texels were sampled (the cost that scales with frames)."""
    completions: int = 0
    texture_ms: float = 0.0
    """Wall time spent on texture work so far, milliseconds."""
    _views: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.n < 1:
            raise ValueError(f"n must be at least 1, got {self.n}")

    def wants(self, key: int, score: float) -> bool:
        """Would a view of this score enter ``key``'s top n?"""
        v = self._views.get(key, [])
        return len(v) < self.n or score > self.min_gain * min(x.score for x in v)

    def offer_frame(self, image_rgb: np.ndarray, cam: CameraIntrinsics, fits: list[VehicleFit],
                    instance_map: np.ndarray, candidates: list[tuple[int, int]], frame_index: int = -1) -> None:
        """Consider one frame's views: ``candidates`` are (key, fit index) pairs; ``instance_map``
        is the frame's observed instance map (fit k is label k + 1)."""
        import time

        from perceive.texture.api import visible_states
        from perceive.texture.complete import TexelState

        t0 = time.perf_counter()
        im = np.asarray(instance_map)
        area = np.bincount(im.ravel(), minlength=len(fits) + 1)
        chosen = []
        for key, k in candidates:
            score = float(area[k + 1]) * float(fits[k].confidence)
            if score > 0 and self.wants(key, score):
                chosen.append((key, k, score))
        if chosen:
            states = visible_states(image_rgb, cam, fits, self.template, im, only=[k for _, k, _ in chosen])
            for (key, k, score), st in zip(chosen, states):
                # Kept in float32 (about 2.8 MB a view instead of 5.4): n views of every live track
                # are held at once, and sampled colours do not need more.
                st = TexelState(rgb=st.rgb.astype(np.float32), confidence=st.confidence.astype(np.float32),
                                source=st.source)
                v = self._views.setdefault(key, [])
                v.append(_View(score, int(frame_index), float(fits[k].confidence), st))
                v.sort(key=lambda x: -x.score)
                del v[self.n:]
            self.textured_views += len(chosen)
        self.texture_ms += (time.perf_counter() - t0) * 1e3

    def pending(self) -> list[int]:
        """Keys that hold views (a copy: :meth:`texture` and :meth:`drop` remove them)."""
        return list(self._views)

    def drop(self, key: int) -> None:
        self._views.pop(key, None)

    def texture(self, key: int) -> VehicleTexture | None:
        """The fused, completed texture of ``key``'s kept views (and forget them); None without views."""
        import time

        from perceive.texture.api import complete_state
        from perceive.texture.complete import TexelState
        from perceive.texture.fuse import fuse_visible

        views = self._views.pop(key, [])
        if not views:
            return None
        t0 = time.perf_counter()
        states = [TexelState(rgb=v.state.rgb.astype(np.float64), confidence=v.state.confidence.astype(np.float64),
                             source=v.state.source) for v in views]
        fused = states[0] if len(states) == 1 else fuse_visible(states, [v.weight for v in views])
        tex, _ = complete_state(fused, self.template)
        self.completions += 1
        self.texture_ms += (time.perf_counter() - t0) * 1e3
        return tex
