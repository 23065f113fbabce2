"""Settings of the track-level refit: noise of each term, the motion bounds and the solver."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np


@dataclass(frozen=True)
class RefitConfig:
    """Settings of :func:`tracking.refit.refit_tracks` (units in each field's docstring)."""

    enabled: bool = True
    """Refit every finished track over all its frames (False: the tracker's smoothed tracks as they are)."""
    min_observations: int = 3
    """Tracks with fewer observed frames are left as the tracker made them."""

    # --- observation terms --------------------------------------------------------------------
    depth_frac: float = 0.10
    """Standard deviation of a single-frame fit along the line of sight per metre of range."""
    lateral_frac: float = 0.02
    """Standard deviation across the line of sight per metre of range (the box pins it)."""
    position_floor_m: float = 0.2
    """Smallest standard deviation of a fitted position, metres (near vehicles)."""
    yaw_std_deg: float = 12.0
    """Standard deviation of a fitted yaw, degrees, modulo 180 degrees (fits flip front and back)."""
    box_std_px: float = 3.0
    """Standard deviation of a detection box edge against the projected 3D box, pixels."""
    box_border_px: float = 2.0
    """Box edges this close to the image border are cut by it and left out."""
    ground_std_m: float = 0.05
    """Standard deviation of the vehicle's bottom face above the frame's road plane, metres."""
    dense: bool = False
    """Reproject each frame's dense correspondences (``VehicleEvidence.samples``) from the track's one
    shape with the step's pose. Off by default: on the four exact-box 60-frame generated clips it
    did not win (docs/design.md#track-level-refit has the table)."""
    dense_points: int = 40
    """At most this many dense correspondences per frame."""
    dense_std_px: float = 16.0
    """Standard deviation of a dense correspondence's reprojection, pixels: far above the pixel noise,
    because a frame's correspondences share its errors (part-map bias, the track's shape against the
    frame's); at 4 px the refitted tracks followed each frame's fit and broke the motion bounds."""
    dense_replaces_position: bool = False
    """Leave out the fitted-position terms of frames with at least ``dense_min_points`` dense
    correspondences (the fit's position came from the same correspondences)."""
    dense_min_points: int = 6
    """Fewer dense correspondences than this: the frame's fitted position is kept whatever
    ``dense_replaces_position`` says."""
    loss: str = "soft_l1"
    """Robust loss of ``scipy.optimize.least_squares`` on the whitened residuals: a bad frame (a depth
    spike, a wrong association) costs linearly, not quadratically."""
    f_scale: float = 1.5
    """Whitened residual at which the robust loss turns linear (standard deviations)."""

    # --- motion model (per step: position, heading, speed, yaw rate; velocity along heading) ----
    accel_std: float = 1.0
    """Standard deviation of the longitudinal acceleration, m/s^2."""
    accel_max: float = 6.0
    """Acceleration beyond this is penalised hard (bound), m/s^2."""
    yaw_accel_std: float = 0.3
    """Standard deviation of the yaw acceleration, rad/s^2."""
    yaw_rate_max: float = 1.0
    """Bound on the yaw rate, rad/s."""
    lateral_accel_max: float = 6.0
    """Speed times yaw rate beyond this is penalised hard, m/s^2."""
    slip_std: float = 0.2
    """Standard deviation of the velocity across the heading (lateral slip), m/s."""
    speed_max: float = 45.0
    """Bound on the speed, m/s; speeds below ``-reverse_max`` are ruled out too."""
    reverse_max: float = 3.0
    """Largest reversing speed, m/s."""
    step_std_m: float = 0.02
    """Standard deviation of the along-heading position error of one step of the integration,
    metres (the model's slack)."""
    z_step_std_m: float = 0.03
    """Standard deviation of the height change per step, metres."""
    bound_weight: float = 30.0
    """Whitening of a bound violation: residual = weight * excess / bound."""

    # --- solver and model selection -------------------------------------------------------------
    max_nfev: int = 10
    """Largest number of function evaluations per solve (``least_squares``' ``max_nfev``): with
    'dogbox' a generated 40-frame turning track comes out the same as with 20 (trajectory RMS 0.16 m),
    and on three generated 40-frame clips the scores are the same to 0.005 m at two thirds of the time."""
    moving_method: str = "dogbox"
    """``least_squares``' method for the moving model: 'dogbox' (its few active bounds make it cheaper
    per iteration than 'trf' here: 0.37 against 0.66 s CPU on a generated 40-frame turning track, the
    same trajectory error) or 'trf'."""
    tol: float = 1e-4
    """``least_squares``' ``ftol`` and ``xtol`` (relative change of the cost and of the parameters)."""
    static_min_observations: int = 10
    """A track is static only with at least this many observed frames ... """
    static_min_span_s: float = 1.0
    """... over at least this many seconds; shorter tracks are moving (on a generated 40-frame driving
    clip 7 of 8 tracks chosen static were moving vehicles seen for 3-13 frames)."""
    static_max_speed: float = 2.0
    """m/s: a track whose moving solution's median speed exceeds this is moving whatever BIC says (on
    generated clips the parked cars' moving solutions drove at 0.02-1.0 m/s; the moving vehicles BIC
    called static, 50-60 m away, at 12-13 m/s)."""
    bic_margin: float = 0.0
    """The moving model is chosen where its BIC is lower than the static model's by more than this."""

    def __post_init__(self) -> None:
        if self.min_observations < 2:
            raise ValueError("min_observations must be at least 2")
        positive = ("depth_frac", "lateral_frac", "position_floor_m", "yaw_std_deg", "box_std_px",
                    "ground_std_m", "dense_std_px", "f_scale", "static_max_speed", "accel_std", "accel_max", "yaw_accel_std", "yaw_rate_max",
                    "lateral_accel_max", "slip_std", "speed_max", "step_std_m", "z_step_std_m", "bound_weight")
        bad = [n for n in positive if not getattr(self, n) > 0]
        if bad:
            raise ValueError(f"refit settings must be positive: {', '.join(bad)}")
        if self.loss not in ("linear", "soft_l1", "huber", "cauchy", "arctan"):
            raise ValueError(f"unknown robust loss {self.loss!r}")
        if self.moving_method not in ("trf", "dogbox"):
            raise ValueError(f"moving_method must be 'trf' or 'dogbox', got {self.moving_method!r}")
        if self.dense_points < 0 or self.dense_min_points < 0:
            raise ValueError("dense_points and dense_min_points must be at least 0")
        if self.max_nfev < 1 or self.reverse_max < 0 or not self.tol > 0:
            raise ValueError("max_nfev >= 1, reverse_max >= 0 and tol > 0 are required")

    @property
    def yaw_std(self) -> float:
        """Fitted yaw standard deviation, radians."""
        return float(np.radians(self.yaw_std_deg))

    def with_(self, **changes) -> RefitConfig:
        """A copy with some fields changed."""
        return replace(self, **changes)


DEFAULT = RefitConfig()
"""Monocular fits at 10-30 fps: about 10 % depth noise, occasional 180-degree flips."""
