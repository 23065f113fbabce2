"""Single-frame perception: detect -> dense head -> initial position -> fit pose and shape -> texture.

:class:`Perceiver` holds the loaded components (thin state); ``perceive(frame)`` returns the frozen
:class:`core.types.FramePerception` that tracking consumes, plus the intermediate dense
results for visualisation.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from core.log import get_logger
from core.types import DenseCorrespondence, Frame, FramePerception, GroundPlane, TexturedVehicle
from perceive.config import CameraConfig, NetworkConfig, PerceiveConfig
from perceive.dense_maps import instance_map_from_dense
from perceive.fitting.fit import FitPrior, Fitter
from perceive.fitting.ground import position_on_ground
from perceive.fitting.heavy_refit import HeavyRefitter
from perceive.fitting.sanity import SanityConfig, implausibility

log = get_logger(__name__)

__all__ = ["DEFAULT_GROUND", "FrameResult", "NetworkConfig", "PerceiveConfig", "Perceiver"]


@dataclass(frozen=True)
class FrameResult:
    """Perception of one frame with its intermediate products."""

    perception: FramePerception
    """What tracking consumes."""
    dense: tuple[DenseCorrespondence, ...]
    """Dense results of the reconstructed vehicles, in the order of perception.vehicles."""
    timings_ms: dict[str, float] = field(default_factory=dict)
    """Per-stage wall time of this frame, milliseconds."""


DEFAULT_GROUND: GroundPlane = CameraConfig().plane()
"""The ground plane :meth:`Perceiver.perceive` and :meth:`Perceiver.fit_dense` use unless given one: a
level camera :data:`perceive.config.DEFAULT_CAMERA_HEIGHT_M` (1.65 m) over the road
(``CameraConfig()``)."""
DEFAULT_GROUND.normal.setflags(write=False)  # shared by every call: read-only


class Perceiver:
    """Loaded detector, dense head, fitter (and texturer)."""

    def __init__(self, cfg: PerceiveConfig = PerceiveConfig(), detector=None, labels=None):
        from perceive.detect import build_detector
        from perceive.network.device import resolve_device
        from perceive.network.infer import DenseHead
        from perceive.vehicle_model import load_default_model

        self.cfg = cfg
        self.model = load_default_model()
        self.detector = detector or build_detector(cfg.detect, labels=labels)
        net = cfg.network
        device = resolve_device(net.device)
        if device == "cpu":
            import torch

            torch.set_num_threads(net.torch_threads)
        self.dense_head = DenseHead(net.dense_weights, device, self.model.template.mesh)
        self.fitter = Fitter(self.model, cfg.fit)
        self.position_net = None
        if cfg.initial_position == "learned":
            from perceive.network.position_net import LearnedPosition

            self.position_net = LearnedPosition(net.position_weights, self.model.template.mesh,
                                                self.model.basis.mean_vertices, lookup=self.fitter.lookup)
        self._type_heights = np.asarray(self.model.basis.type_dims_mean)[:, 2]
        self._sanity_cfg = SanityConfig(max_range_m=cfg.max_range_m, size_source=cfg.fit.size_source or "kitti")
        self.heavy = HeavyRefitter(cfg.fit) if cfg.heavy_templates else None
        self.texturer = None
        if cfg.texture:
            from perceive.texture import texture_vehicles

            self.texturer = texture_vehicles

    @property
    def makes_textures(self) -> bool:
        """Whether this perceiver textures vehicles (``cfg.texture`` and a texturer could be loaded)."""
        return self.texturer is not None

    def mesh(self, shape_coeffs: np.ndarray, template: str = "car"):
        """The mesh of ``shape_coeffs`` in ``template``'s shape space (a ``tracking.finalize.MeshFn``)."""
        if template == "car":
            return self.model.mesh(shape_coeffs)
        from perceive.vehicle_model.heavy import heavy_model

        return heavy_model(template).mesh(shape_coeffs)

    def _sane(self, fit, cam, plane) -> bool:
        """Whether a fit passes the sanity filter (always, with ``sanity`` off); says why not at debug level."""
        if not self.cfg.sanity:
            return True
        if fit.template != "car" and self.heavy is not None:
            reason = self.heavy.implausibility(fit, cam, plane, self._sanity_cfg)
        else:
            reason = implausibility(fit, cam, plane, self._sanity_cfg, self.model)
        if reason is not None:
            b = fit.detection.box_xyxy if fit.detection is not None else np.full(4, np.nan)
            log.debug("dropped the vehicle of box (%.0f, %.0f, %.0f, %.0f): %s", *b, reason)
        return reason is None

    def detect_dense(self, frame: Frame, frame_id: str | None = None
                     ) -> tuple[list[DenseCorrespondence], dict[str, float]]:
        """Detections and their dense results (the frame-only, ground-independent part of
        :meth:`perceive`); ``frame_id`` names the gt detector's label file."""
        times = {}
        t0 = time.perf_counter()
        # frame_id names the label file of the gt backend (KITTI style: 000042.txt for frame 42).
        dets = [d for d in self.detector.detect(np.asarray(frame.image), frame_id=frame_id or f"{frame.index:06d}")
                if d.box_xyxy[3] - d.box_xyxy[1] >= self.cfg.min_box_px]
        times["detect"] = (time.perf_counter() - t0) * 1e3
        t0 = time.perf_counter()
        dense = self.dense_head.predict(np.asarray(frame.image), dets)
        dense = [d for d in dense if int(d.mask.sum()) >= self.cfg.min_mask_cells]
        times["dense"] = (time.perf_counter() - t0) * 1e3
        return dense, times

    def fit_dense(self, frame: Frame, dense: list[DenseCorrespondence], ground: GroundPlane | None = DEFAULT_GROUND,
                  priors: list[FitPrior | None] | None = None, texture: bool | None = None,
                  T_world_from_cam: np.ndarray | None = None, times: dict[str, float] | None = None) -> FrameResult:
        """Initial positions, pose/shape fits and (optionally) textures of a frame's dense results.

        ``ground``: the plane (n, d) in the camera frame for the fitting's ground prior and the initial
        depths (default :data:`DEFAULT_GROUND`), or None for no ground prior (the vehicles' size priors
        alone set their distance).
        ``texture``: None follows the configuration. ``priors``: one per dense result (or None)."""
        import dataclasses

        from perceive.network.position import geometric_position

        times = dict(times or {})
        plane = ground
        t0 = time.perf_counter()
        cam = frame.camera
        with_pos = []
        learned = self.position_net.predict_many(dense, cam) if self.position_net is not None else [None] * len(dense)
        for d, pos in zip(dense, learned):
            ti = int(np.argmax(d.type_probs))
            if pos is None and plane is not None:
                pos = position_on_ground(d, cam, plane)
            if pos is None:
                pos = geometric_position(d, cam, float(self._type_heights[ti]), None)
            with_pos.append(dataclasses.replace(d, position_cam=pos))
        dense = with_pos
        times["dense"] = times.get("dense", 0.0) + (time.perf_counter() - t0) * 1e3
        t0 = time.perf_counter()
        fits = self.fitter.fit_frame(dense, cam, ground=plane, priors=priors)
        if self.heavy is not None:
            fits = self.heavy.refit_frame(fits, dense, cam, ground=plane, priors=priors)
        kept = [(f, d) for f, d in zip(fits, dense) if f is not None and self._sane(f, cam, plane)]
        times["fit"] = (time.perf_counter() - t0) * 1e3
        t0 = time.perf_counter()
        textures = [None] * len(kept)
        do_texture = self.makes_textures and (texture is None or texture)
        if do_texture and kept:
            textures = self.texturer(np.asarray(frame.image), cam, [f for f, _ in kept], self.model.template,
                                     instance_map=instance_map_from_dense([d for _, d in kept], cam))
        times["texture"] = (time.perf_counter() - t0) * 1e3
        vehicles = tuple(TexturedVehicle(fit=f, texture=tx) for (f, _), tx in zip(kept, textures))
        fp = FramePerception(frame_index=frame.index, time_s=frame.time_s, camera=cam, vehicles=vehicles,
                             T_world_from_cam=T_world_from_cam)
        return FrameResult(perception=fp, dense=tuple(d for _, d in kept), timings_ms=times)

    def perceive(self, frame: Frame, priors: list[FitPrior | None] | None = None,
                 T_world_from_cam: np.ndarray | None = None, frame_id: str | None = None,
                 ground: GroundPlane | None = DEFAULT_GROUND, texture: bool | None = None) -> FrameResult:
        """Perceive one frame; ``frame_id`` names its label file for the gt detector (default: the
        zero-padded frame index, KITTI style). ``priors`` must match the frame's dense results one
        to one, so a caller with per-vehicle priors uses :meth:`detect_dense` and :meth:`fit_dense`."""
        dense, times = self.detect_dense(frame, frame_id)
        return self.fit_dense(frame, dense, ground, priors, texture, T_world_from_cam, times)
