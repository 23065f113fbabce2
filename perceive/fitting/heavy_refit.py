"""Trucks and buses refitted with their own templates (docs/design.md#heavy-vehicles).

Every vehicle is first fitted with the car template. Where the class that fit implies
(:func:`core.vehicle_class.fit_class`: body type, fitted size, and the box's height at the fitted
depth where the detector says truck or bus) is truck or bus, the vehicle is fitted again with every
heavy template (``core.vehicle_class.CLASS_TEMPLATES``: box truck and tanker for a truck, bus for a
bus), on the same dense correspondences, with that template's shape space and its own size
statistics as the size prior (``size_source='model'``: the KITTI priors know only cars and vans).
The most confident heavy fit that is still large replaces the car fit, and its template sets the
class; the templates of the class the car fit implied (where COCO's label chose truck or bus) get
:data:`CLASS_MARGIN` of confidence ahead, so COCO only breaks near-ties. Where no heavy fit is
large, the car fit stays.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from core.types import CameraIntrinsics, DenseCorrespondence, GroundPlane, VehicleFit
from core.vehicle_class import CLASS_TEMPLATES, fit_class, is_large
from perceive.fitting.config import FitConfig
from perceive.fitting.fit import FitPrior, Fitter, occlusion_masks
from perceive.fitting.sanity import SanityConfig, implausibility

CLASS_MARGIN = 0.05
"""Confidence head start of the heavy templates of the class the car fit implied."""


class HeavyRefitter:
    """Heavy-template fitters, built on first use (about a second each)."""

    def __init__(self, cfg: FitConfig):
        self.cfg = dataclasses.replace(cfg, size_source="model")
        self._fitters: dict[str, Fitter] = {}

    def fitter(self, template: str) -> Fitter:
        """The fitter of one heavy template."""
        if template not in self._fitters:
            from perceive.vehicle_model.heavy import heavy_model

            self._fitters[template] = Fitter(heavy_model(template), self.cfg)
        return self._fitters[template]

    def refit(self, fit: VehicleFit, dense: DenseCorrespondence, cam: CameraIntrinsics,
              ignore: np.ndarray | None = None, ground: GroundPlane | None = None,
              prior: FitPrior | None = None) -> VehicleFit:
        """``fit`` refitted with the heavy templates of its class, or ``fit`` itself where its class
        is car or van, or no heavy fit succeeds and stays large."""
        if fit.template != "car":
            return fit
        cls = fit_class(fit, cam.fy)
        if cls not in CLASS_TEMPLATES:
            return fit
        best, best_score = None, -np.inf
        for heavy_cls, templates in CLASS_TEMPLATES.items():
            for template in templates:
                heavy = self.fitter(template).fit(dense, cam, ignore, ground, prior)
                if heavy is None or not is_large(heavy.dimensions_lwh):
                    continue
                score = heavy.confidence + (CLASS_MARGIN if heavy_cls == cls else 0.0)
                if score > best_score:
                    best, best_score = dataclasses.replace(heavy, template=template), score
        return fit if best is None else best

    def refit_frame(self, fits: list[VehicleFit | None], denses: list[DenseCorrespondence],
                    cam: CameraIntrinsics, ground: GroundPlane | None = None,
                    priors: list[FitPrior | None] | None = None) -> list[VehicleFit | None]:
        """:meth:`refit` over one frame's fits (None entries stay None); cells another vehicle's mask
        claims are ignored as in :meth:`Fitter.fit_frame`."""
        large = [f is not None and fit_class(f, cam.fy) in CLASS_TEMPLATES for f in fits]
        if not any(large):
            return list(fits)
        ignores = occlusion_masks(denses)
        priors = priors or [None] * len(fits)
        return [self.refit(f, d, cam, ignores[i], ground, priors[i]) if large[i] else f
                for i, (f, d) in enumerate(zip(fits, denses, strict=True))]

    def implausibility(self, fit: VehicleFit, cam: CameraIntrinsics, plane: GroundPlane | None,
                       cfg: SanityConfig) -> str | None:
        """The sanity filter's verdict on a heavy fit: dimensions against its own template's range."""
        return implausibility(fit, cam, plane, dataclasses.replace(cfg, size_source="model"),
                              self.fitter(fit.template).model)
