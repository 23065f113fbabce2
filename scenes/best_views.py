"""Texture each track from its best few views instead of from every frame.

Texturing a view costs two things: sampling the visible texels through the fitted meshes (one
z-buffer of the vehicles over the view) and completing the atlas (part, symmetric and Poisson prior
filling). Per frame completion is wasted in a video: the track's fused texture is completed again
from the fused visible texels anyway. So capture keeps, per track, its ``n`` best views (largest
unoccluded, in-image mask area times fit confidence: the closest, least occluded, least truncated
looks), chosen before anything is rendered; only when the track ends are those ``n`` views sampled,
fused and completed once. A kept view holds the window of the frame the vehicle can cover (and the
frame's fits, which may occlude it), so memory stays bounded: at most ``n`` windows per live track;
an ended track keeps only its atlas.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from core.log import get_logger
from core.types import CameraIntrinsics, VehicleFit, VehicleTexture

log = get_logger(__name__)


@dataclass(frozen=True)
class ViewCrop:
    """One kept view of a vehicle: the window of its frame the fitted mesh can cover."""

    image: np.ndarray
    """(h, w, 3) uint8 RGB pixels of the window."""
    instance_map: np.ndarray
    """(h, w) int32 observed instance labels of the window (``j + 1`` for ``fits[j]``)."""
    camera: CameraIntrinsics
    """The window's camera (``core.camera.crop_camera`` of the frame's)."""
    fits: tuple[VehicleFit, ...]
    """Every fit of the frame (the others may occlude this one), camera frame."""
    k: int
    """This vehicle's index in ``fits``."""


def crop_view(image_rgb: np.ndarray, cam: CameraIntrinsics, fits: list[VehicleFit], instance_map: np.ndarray,
              k: int) -> ViewCrop | None:
    """The window of one frame that fit ``k`` can cover (None when it projects outside the image);
    sampling it gives the texels sampling the whole frame would."""
    from core.camera import crop_camera
    from perceive.texture.visible import view_window

    w = view_window(cam, fits[k])
    if w is None:
        return None
    r0, r1, c0, c1 = w
    return ViewCrop(np.array(image_rgb[r0:r1, c0:c1], copy=True),
                    np.array(instance_map[r0:r1, c0:c1], np.int32, copy=True), crop_camera(cam, w), tuple(fits), k)


@dataclass
class _View:
    score: float
    frame_index: int
    weight: float
    crop: ViewCrop


@dataclass
class BestViews:
    """Per-key (a tracker record) top-``n`` views; ``texture(key)`` samples, fuses and completes them."""

    n: int
    template: object
    """The vehicle model's template the fits are made with (its atlas layout and prior)."""
    min_gain: float = 1.25
    """Once ``n`` views are kept, a new one must score this much more than the worst kept one: a
    vehicle coming closer grows a little every frame, and without the margin nearly every frame
    would be copied only to be replaced by the next."""
    fusion: object = None
    """perceive.texture.fuse.FusionConfig of the views' fusion (None: its defaults)."""
    textured_views: int = 0
    """Views whose visible texels were sampled (at most ``n`` per track)."""
    completions: int = 0
    texture_ms: float = 0.0
    """Wall time spent on texture work so far, milliseconds."""
    texture_cpu_ms: float = 0.0
    """CPU time of this process spent on texture work so far, milliseconds (on a loaded machine
    the wall time says more about the load than about the work)."""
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
        is the frame's observed instance map (fit k is label k + 1). Nothing is rendered here: a
        view that enters a top ``n`` is kept as its window."""
        import time

        t0, c0 = time.perf_counter(), time.process_time()
        im = np.asarray(instance_map)
        area = np.bincount(im.ravel(), minlength=len(fits) + 1)
        for key, k in candidates:
            score = float(area[k + 1]) * float(fits[k].confidence)
            if score <= 0 or not self.wants(key, score):
                continue
            crop = crop_view(image_rgb, cam, fits, im, k)
            if crop is None:
                continue
            v = self._views.setdefault(key, [])
            v.append(_View(score, int(frame_index), float(fits[k].confidence), crop))
            v.sort(key=lambda x: -x.score)
            del v[self.n:]
        self.texture_ms += (time.perf_counter() - t0) * 1e3
        self.texture_cpu_ms += (time.process_time() - c0) * 1e3

    def pending(self) -> list[int]:
        """Keys that hold views (a copy: :meth:`texture` and :meth:`drop` remove them)."""
        return list(self._views)

    def drop(self, key: int) -> None:
        self._views.pop(key, None)

    def texture(self, key: int) -> VehicleTexture | None:
        """The fused, completed texture of ``key``'s kept views (and forget them); None without views."""
        import time

        from perceive.texture.api import complete_state, visible_states
        from perceive.texture.fuse import fuse_template_views

        views = self._views.pop(key, [])
        if not views:
            return None
        t0, c0 = time.perf_counter(), time.process_time()
        states = []
        for v in views:
            c = v.crop
            states += visible_states(c.image, c.camera, list(c.fits), self.template, c.instance_map, only=[c.k])
        self.textured_views += len(views)
        fused = fuse_template_views(states, [v.weight for v in views], self.template, self.fusion)
        tex, _ = complete_state(fused, self.template)
        self.completions += 1
        self.texture_ms += (time.perf_counter() - t0) * 1e3
        self.texture_cpu_ms += (time.process_time() - c0) * 1e3
        return tex
