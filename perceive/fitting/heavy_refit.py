"""Trucks and buses refitted with their own templates (docs/design.md#heavy-vehicles).

Every vehicle is first fitted with the car template. A vehicle is a candidate when the class that
fit implies (:func:`core.vehicle_class.fit_class`: body type, fitted size, and the box's height at
the fitted depth where the detector says truck or bus) is truck or bus, when the detector says
truck or bus, or when the car fit is van-sized: the car template's size prior squashes a truck to a
van's size, so the car fit alone rarely says large (``permo eval heavy``: with the car template
alone, half the rendered heavy vehicles get their class with COCO's label right, none without it).
A candidate is fitted again with every heavy template
(``core.vehicle_class.CLASS_TEMPLATES``: box truck and tanker for a truck, bus for a bus) on the
same dense correspondences, with that template's shape space and its own size statistics as the
size prior (``size_source='model'``: the KITTI priors know only cars and vans), started from the car
fit's heading (:data:`PRIOR_SIGMA_M`). The templates of
the preferred class (the car fit's where it is large, else COCO's) get :data:`CLASS_MARGIN` of
confidence ahead, so between truck and bus the image decides unless it is a near-tie. The best heavy
fit that is still large replaces the car fit, and its template sets the class, where the car fit was
large already or where the heavy fit is at least as confident as the car fit: neither COCO's label
nor a van's size makes a vehicle large, only a heavy template that explains the image as well.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from core.types import CameraIntrinsics, DenseCorrespondence, GroundPlane, VehicleFit
from core.vehicle_class import CLASS_TEMPLATES, fit_class, is_large
from perceive.fitting.config import FitConfig
from perceive.fitting.fit import FitPrior, Fitter, occlusion_masks
from perceive.fitting.sanity import SanityConfig, implausibility

PRIOR_SIGMA_M = 1e3
"""Standard deviation (metres) of the car fit's position as the heavy fits' pose prior: the prior
starts their pose and skips the yaw hypotheses; a car's depth is no evidence for a truck's (held
at 0.3 of the range it kept rendered buses 20% too close)."""

CLASS_MARGIN = 0.05
"""Confidence head start of the heavy templates of the class the car fit implied."""


CANDIDATE_LENGTH_M = 5.2
"""A car-template fit at least this long (metres) is a candidate whatever COCO says: the KITTI size
prior holds a truck fitted with the car template near the prior's largest family, the van (5.07 m)."""
CANDIDATE_HEIGHT_M = 2.05
"""... or at least this tall (metres; the KITTI van mean is 2.21 m)."""


def is_candidate(fit: VehicleFit, cam: CameraIntrinsics) -> bool:
    """Whether a car-template fit is refitted with the heavy templates: its class is truck or bus,
    the detector says truck or bus, or it is van-sized (:data:`CANDIDATE_LENGTH_M`,
    :data:`CANDIDATE_HEIGHT_M`)."""
    if fit.template != "car":
        return False
    label = None if fit.detection is None else fit.detection.label
    length, _, height = (float(v) for v in fit.dimensions_lwh)
    return (label in CLASS_TEMPLATES or length >= CANDIDATE_LENGTH_M or height >= CANDIDATE_HEIGHT_M
            or fit_class(fit, cam.fy) in CLASS_TEMPLATES)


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
        """``fit`` refitted with the heavy templates, or ``fit`` itself where it is no candidate or no
        heavy fit wins (see the module docstring)."""
        if not is_candidate(fit, cam):
            return fit
        cls = fit_class(fit, cam.fy)
        large = cls in CLASS_TEMPLATES
        if not large:
            cls = fit.detection.label
        best, best_score = None, -np.inf
        if prior is None:
            # The car fit's heading starts the heavy fits, so the four yaw hypotheses are not solved
            # again for every template; its position is a car's (too close), so it holds nothing.
            prior = FitPrior(fit.T_cam_from_vehicle, sigma_t_m=PRIOR_SIGMA_M)
        for heavy_cls, templates in CLASS_TEMPLATES.items():
            for template in templates:
                heavy = self.fitter(template).fit(dense, cam, ignore, ground, prior)
                if heavy is None or not is_large(heavy.dimensions_lwh):
                    continue
                score = heavy.confidence + (CLASS_MARGIN if heavy_cls == cls else 0.0)
                if score > best_score:
                    best, best_score = dataclasses.replace(heavy, template=template), score
        if best is None or not (large or best.confidence >= fit.confidence):
            return fit
        return best

    def refit_frame(self, fits: list[VehicleFit | None], denses: list[DenseCorrespondence],
                    cam: CameraIntrinsics, ground: GroundPlane | None = None,
                    priors: list[FitPrior | None] | None = None) -> list[VehicleFit | None]:
        """:meth:`refit` over one frame's fits (None entries stay None); cells another vehicle's mask
        claims are ignored as in :meth:`Fitter.fit_frame`."""
        todo = [f is not None and is_candidate(f, cam) for f in fits]
        if not any(todo):
            return list(fits)
        ignores = occlusion_masks(denses)
        priors = priors or [None] * len(fits)
        return [self.refit(f, d, cam, ignores[i], ground, priors[i]) if todo[i] else f
                for i, (f, d) in enumerate(zip(fits, denses, strict=True))]

    def implausibility(self, fit: VehicleFit, cam: CameraIntrinsics, plane: GroundPlane | None,
                       cfg: SanityConfig) -> str | None:
        """The sanity filter's verdict on a heavy fit: dimensions against its own template's range."""
        return implausibility(fit, cam, plane, dataclasses.replace(cfg, size_source="model"),
                              self.fitter(fit.template).model)
