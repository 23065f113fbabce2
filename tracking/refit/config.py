"""Settings of the track-level refit: noise of each term, the motion bounds and the solver."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from tracking.refit.bounded import MARGIN, MotionBounds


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
    loss: str = "soft_l1"
    """Robust loss of ``scipy.optimize.least_squares`` on the whitened residuals: a bad frame (a depth
    spike, a wrong association) costs linearly, not quadratically."""
    f_scale: float = 1.5
    """Whitened residual at which the robust loss turns linear (standard deviations)."""

    # --- motion model (bounded controls: tracking.refit.bounded; velocity along the heading) ------
    accel_std: float = 1.0
    """Standard deviation of the longitudinal acceleration (the controls' random-walk prior), m/s^2."""
    accel_max: float = 6.0
    """Bound on the longitudinal acceleration, m/s^2 (hard: the control's box bound)."""
    yaw_accel_std: float = 0.3
    """Standard deviation of the change of the yaw rate per second, rad/s^2."""
    yaw_rate_max: float = 1.0
    """Bound on the yaw rate at any speed, rad/s (hard)."""
    yaw_rate_floor: float = 0.3
    """Yaw rate allowed at low speed whatever the turning radius, rad/s (hard)."""
    min_turn_radius_m: float = 5.0
    """Smallest turning radius, metres: the yaw rate is at most speed / radius above the floor (hard)."""
    lateral_accel_max: float = 6.0
    """Bound on speed times yaw rate, m/s^2 (hard); with ``accel_max`` it bounds the magnitude of the
    acceleration, so the defaults keep the export check's 12 m/s^2."""
    speed_max: float = 40.0
    """Bound on the speed, m/s (hard); speeds below ``-reverse_max`` are ruled out too."""
    reverse_max: float = 3.0
    """Largest reversing speed, m/s (the export check tests the heading against the travel from 3 m/s)."""
    z_step_std_m: float = 0.03
    """Standard deviation of the height change per step, metres."""
    guess_sigma_m: float = 1.0
    """The moving model starts from controls that follow the track's poses (soft-L1 at this scale,
    metres), then is solved against the evidence."""
    window_states: int = 120
    """Longer tracks are solved in windows of this many states, each anchored at the state where it
    takes over from the one before (the cost stays linear in the length)."""
    window_overlap: int = 30
    """States shared by consecutive windows (the earlier window's last ones are solved again)."""

    # --- solver and model selection -------------------------------------------------------------
    max_nfev: int = 10
    """Largest number of function evaluations per solve (``least_squares``' ``max_nfev``)."""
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
                    "ground_std_m", "f_scale", "static_max_speed", "accel_std", "accel_max", "yaw_accel_std", "yaw_rate_max",
                    "lateral_accel_max", "speed_max", "z_step_std_m", "min_turn_radius_m", "guess_sigma_m")
        bad = [n for n in positive if not getattr(self, n) > 0]
        if bad:
            raise ValueError(f"refit settings must be positive: {', '.join(bad)}")
        if self.loss not in ("linear", "soft_l1", "huber", "cauchy", "arctan"):
            raise ValueError(f"unknown robust loss {self.loss!r}")
        if self.max_nfev < 1 or self.reverse_max < 0 or self.yaw_rate_floor < 0 or not self.tol > 0:
            raise ValueError("max_nfev >= 1, reverse_max >= 0, yaw_rate_floor >= 0 and tol > 0 are required")
        if not 2 <= self.window_overlap < self.window_states - 2:
            raise ValueError("window_overlap must be at least 2 and leave more than 2 new states per window")

    def motion_bounds(self) -> MotionBounds:
        """The moving model's hard bounds (a hair inside these settings, for rounding)."""
        m = MARGIN
        return MotionBounds(speed_max=m * self.speed_max, reverse_max=m * self.reverse_max,
                            accel_max=m * self.accel_max, lateral_accel_max=m * self.lateral_accel_max,
                            yaw_rate_max=m * self.yaw_rate_max, yaw_rate_floor=m * self.yaw_rate_floor,
                            min_turn_radius_m=self.min_turn_radius_m / m)

    @property
    def yaw_std(self) -> float:
        """Fitted yaw standard deviation, radians."""
        return float(np.radians(self.yaw_std_deg))

    def with_(self, **changes) -> RefitConfig:
        """A copy with some fields changed."""
        return replace(self, **changes)


DEFAULT = RefitConfig()
"""Monocular fits at 10-30 fps: about 10 % depth noise, occasional 180-degree flips."""
