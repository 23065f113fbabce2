"""Tracker settings: one frozen dataclass with documented fields, and named presets."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np


@dataclass(frozen=True)
class TrackerConfig:
    """Settings of :class:`tracking.tracker.Tracker` (units in each field's docstring)."""

    # --- birth and death ---------------------------------------------------------------------
    min_hits: int = 3
    """Associated detections a tentative track needs before it is confirmed (gets an ID)."""
    max_tentative_misses: int = 1
    """A tentative track is dropped after this many consecutive missed frames."""
    max_age: int = 10
    """A confirmed track dies after this many consecutive missed frames (covers occlusion gaps)..."""
    max_coast_s: float = 1.0
    """... and only once its last observation is more than this many seconds old, so that the
    prediction bridges the same time at any frame rate (1 s is 10 frames at 10 fps, 30 at 30 fps)."""
    min_confidence: float = 0.0
    """Observations below this confidence are ignored."""
    birth_min_confidence: float = 0.0
    """Observations below this confidence may continue a confirmed track but never start or confirm
    one (ByteTrack's idea): a weak detection keeps a track through a hard frame, while a weak false
    positive cannot become a track of its own."""
    high_confidence: float = 0.0
    """Observations below this confidence are associated in a second stage, with the tracks the
    stronger ones left unmatched (ByteTrack's two-stage association; 0: one stage). A weak detection
    then never takes a track from a strong one, yet still continues a track it alone is near."""
    min_track_score: float = 0.0
    """Tracks whose score (the mean confidence of their observations, :attr:`core.types.Track.confidence`)
    is below this are left out of the output: every detection may start a track, and the tracks are
    ranked by the evidence of their whole history rather than by the detection that started them."""

    # --- motion model (constant velocity in the world ground plane, yaw with a yaw rate) -----
    accel_std: float = 3.0
    """Process noise: white acceleration in X and Y, m/s^2."""
    accel_z_std: float = 0.3
    """Process noise: white acceleration in Z, m/s^2 (vehicles stay on the ground)."""
    yaw_accel_std: float = 1.5
    """Process noise: white yaw acceleration, rad/s^2."""
    init_speed_std: float = 10.0
    """Prior standard deviation of a new track's velocity per axis, m/s."""
    init_yaw_rate_std: float = 0.5
    """Prior standard deviation of a new track's yaw rate, rad/s."""

    # --- measurement model --------------------------------------------------------------------
    meas_pos_std: float = 0.3
    """Measurement noise of the vehicle position per axis (X, Y), metres; with the camera position
    known it is the floor of the range-dependent noise below."""
    meas_range_frac: float = 0.0
    """Extra noise along the camera's line of sight per metre of range (BEV), where the observation
    knows the camera position (a monocular fit's depth error grows with distance). The along-sight
    standard deviation is hypot(meas_pos_std, meas_range_frac * range). Off by default: with the
    fitting's ground-plane fix the isotropic model tracked better on four 60-frame gt-box clips
    (re-tracking the same recorded fits: mean MOTA 0.82 against 0.69 with 0.05 / 0.015), while
    before it (depth errors about 5 % of the range) 0.05 / 0.015 had helped (MOTA 0.59 -> 0.72)."""
    meas_lateral_frac: float = 0.0
    """Extra noise across the line of sight per metre of range (as ``meas_range_frac``)."""
    meas_z_std: float = 0.15
    """Measurement noise of the vehicle height above the world origin, metres."""
    meas_yaw_std_deg: float = 8.0
    """Measurement noise of the yaw (after the 180-degree correction), degrees."""

    # --- association --------------------------------------------------------------------------
    gate_min_m: float = 2.5
    """Smallest gating radius of the BEV centre distance, metres."""
    gate_sigma: float = 3.5
    """Gating radius in standard deviations of the predicted BEV position (innovation), grows
    while a track is unobserved; the radius is max(gate_min_m, gate_sigma * sigma), capped."""
    gate_max_m: float = 8.0
    """Largest gating radius, metres."""
    weight_3d: float = 1.0
    """Weight of the normalised 3D (BEV) distance term in the assignment cost."""
    weight_2d: float = 0.5
    """Weight of the 2D term (1 - box IoU) where both boxes are known and the track's box is from the
    previous frame."""
    gate_iou_rescue: float = 0.5
    """A pair outside the 3D gate is still feasible where the track's previous-frame box and the
    observation's box overlap at least this much (IoU; 0: off), at a cost above any pair inside the
    gate, for observations at least ``gate_iou_rescue_min_range_m`` from their camera. A far car's
    monocular depth jumps by 5-20 m from frame to frame at 60 m (demo clip) while its box stays put:
    without this every frame started a new tentative track and none lived."""
    gate_iou_rescue_min_range_m: float = 40.0
    """Nearer observations get no rescue: there overlapping boxes are mostly different cars (one
    behind the other), and with it a 60-frame gt-box clip with ego-motion fell from MOTA 0.89 to 0.77
    (fits 2-5 m off joined the wrong tracks)."""

    # --- re-identification after the fact (tracking.reid) ---------------------------------------
    reid_max_gap_s: float = 1.0
    """A track that ended may be continued by one that starts at most this long after its last
    observation, seconds (0: off)."""
    reid_gate_min_m: float = 5.0
    """Smallest gate of the predicted position at the successor's start, metres (a monocular fit's
    depth jumps by several metres at 20-30 m: on a 60-frame synthetic clip with ego-motion 5 m joined
    two more broken tracks than 3 m, and nothing wrong)."""
    reid_gate_max_m: float = 10.0
    """Largest gate (the uncertainty of a second-long prediction grows fast), metres."""
    reid_max_dim_diff_m: float = 0.5
    """Largest difference of the fused length, width or height of the two tracks, metres."""
    reid_max_shape_dist: float = 8.0
    """Largest Euclidean distance of the fused PCA shape coefficients (per-frame fits of one car
    scatter by about 1-2 per coefficient, so this only rules out clearly different shapes)."""
    reid_min_colour_sim: float = 0.6
    """Smallest Bhattacharyya coefficient of the two tracks' colour histograms (where both are
    textured)."""

    # --- heading ------------------------------------------------------------------------------
    heading_min_speed: float = 2.0
    """Speed above which the heading is taken from the motion, m/s."""
    heading_full_speed: float = 5.0
    """Speed at which the output yaw follows the velocity direction fully, m/s (linear blend from
    ``heading_min_speed``)."""
    heading_speed_sigmas: float = 3.0
    """The speed must also exceed this many standard deviations of its estimate."""
    heading_blend_max: float = 0.8
    """Largest weight of the velocity direction in the output yaw (the rest is the filtered yaw)."""
    heading_from_motion: bool = True
    """Let the motion settle the heading: turn a track round whose yaw points against a confident
    motion, and blend the output yaw toward the direction of motion. Only right where the positions
    are world positions: in a moving camera's frame (no ego-motion) a parked car appears to drive
    backwards and would be turned round."""

    # --- output -------------------------------------------------------------------------------
    smooth: bool = True
    """Run the RTS smoother over each finished track."""
    keep_predicted_tail: bool = False
    """Keep predicted (unobserved) states after a track's last observation."""
    max_gap_fill: int = 1000
    """Predicted states between two observations of a track are kept in its output only where the
    gap is at most this many frames; a longer gap is left empty (the track keeps its ID across it)."""
    online: bool = False
    """Causal output: each frame's state is the one the tracker reported at that frame (the filtered
    state, no smoothing over later frames), a track appears only from the frame it is confirmed in
    (its tentative frames are not back-filled), missed frames are never filled afterwards, ended
    tracks are not re-identified, and a track is reported at a frame only while its score so far
    (mean confidence up to that frame) is at least ``min_track_score``."""
    online_coast_frames: int = 1
    """With ``online``: a confirmed track missed for at most this many frames in a row is reported
    at its prediction (AB3DMOT's rule, 1), which is known when the frame is; longer gaps are not."""

    def __post_init__(self) -> None:
        if self.min_hits < 1 or self.max_age < 0 or self.max_tentative_misses < 1:
            raise ValueError("min_hits >= 1, max_age >= 0 and max_tentative_misses >= 1 are required")
        if not (0 < self.gate_min_m <= self.gate_max_m):
            raise ValueError("need 0 < gate_min_m <= gate_max_m")
        if self.reid_max_gap_s < 0 or not (0 < self.reid_gate_min_m <= self.reid_gate_max_m):
            raise ValueError("need reid_max_gap_s >= 0 and 0 < reid_gate_min_m <= reid_gate_max_m")
        if self.max_coast_s < 0:
            raise ValueError("max_coast_s must be >= 0")
        if self.max_gap_fill < 0 or self.online_coast_frames < 0:
            raise ValueError("max_gap_fill and online_coast_frames must be >= 0")
        if not 0.0 <= self.gate_iou_rescue <= 1.0:
            raise ValueError("gate_iou_rescue must be in [0, 1]")
        if not (0.0 <= self.min_track_score <= 1.0 and 0.0 <= self.high_confidence <= 1.0):
            raise ValueError("min_track_score and high_confidence must be in [0, 1]")
        if self.heading_full_speed <= self.heading_min_speed:
            raise ValueError("heading_full_speed must exceed heading_min_speed")

    @property
    def meas_yaw_std(self) -> float:
        """Measurement yaw noise, radians."""
        return float(np.radians(self.meas_yaw_std_deg))

    def with_(self, **changes) -> TrackerConfig:
        """A copy with some fields changed."""
        return replace(self, **changes)


DEFAULT = TrackerConfig()
"""Video at 10-30 fps from a monocular fit (about 0.3 m position noise, occasional 180-degree
yaw flips, short occlusions)."""

NOISY = TrackerConfig(meas_pos_std=0.8, meas_yaw_std_deg=15.0, gate_min_m=4.0, gate_max_m=10.0,
                      min_hits=3, max_age=15, max_coast_s=1.5)
"""Far or poorly fitted vehicles (metre-level noise) and longer occlusions."""

STATIC_CAMERA = TrackerConfig(accel_std=2.0, max_age=20, max_coast_s=2.0)
"""Fixed camera (traffic camera): vehicles leave the view less often, occlusions last longer."""

KITTI = DEFAULT.with_(heading_from_motion=False, min_track_score=0.86)
"""The peer benchmark (``permo eval track --kitti-detections``): ``default`` with the two settings its
input decides. Its positions are LiDAR detections (PointRCNN) in a moving camera's frame without
ego-motion, so the motion cannot settle the heading (parked cars would be turned round); and its
detector's scores rank tracks: every detection may start a track, and a track is kept where the mean
confidence of its detections (sigmoid of PointRCNN's logit) is at least 0.86. The threshold is the
best MOTA of a sweep on the 9 val sequences it is scored on, and held out sequence by sequence
(docs/results.md#track-kitti). Captures keep ``min_track_score`` 0: their observation confidence is
the fit's (detector score and fit residuals), another scale, with no measured threshold."""

PRESETS: dict[str, TrackerConfig] = {"default": DEFAULT, "noisy": NOISY, "static-camera": STATIC_CAMERA,
                                     "kitti": KITTI}


@dataclass(frozen=True)
class PlausibilityConfig:
    """Physical bounds every exported trajectory obeys, and how :func:`tracking.plausibility.make_plausible`
    enforces them (units in each field's docstring)."""

    enabled: bool = True
    """Check and repair the tracks at export (off: the tracks are exported as tracked, figures still
    measured)."""
    max_speed_mps: float = 40.0
    """Largest speed between two consecutive states, m/s (144 km/h)."""
    max_accel_mps2: float = 12.0
    """Largest magnitude of the acceleration (longitudinal and lateral together), m/s^2: above what
    tyres give on dry asphalt (about 10), below what per-frame depth noise produces."""
    max_lateral_accel_mps2: float = 8.0
    """Largest lateral acceleration of a turn, m/s^2: with :attr:`min_turn_radius_m` it bounds the yaw
    rate from the speed, |yaw rate| <= min(v / min_turn_radius_m, max_lateral_accel_mps2 / v)."""
    min_turn_radius_m: float = 5.0
    """Smallest turning radius of a car, metres."""
    yaw_rate_floor_radps: float = 0.3
    """Yaw rate allowed at any speed, rad/s (a car manoeuvring at walking pace, and the slack of the
    speed estimate near standstill)."""
    max_slip_deg: float = 15.0
    """Largest angle between the heading and the direction of travel, degrees, checked where the speed
    is at least :attr:`slip_min_speed_mps` (moving vehicles face their direction of travel)."""
    slip_min_speed_mps: float = 3.0
    """Speed above which the direction of travel is known well enough to check the heading, m/s."""
    smooth_pos_sigma_m: float = 0.5
    """Position noise of the repair smoother, metres: residuals up to about this size are quadratic,
    larger ones (a depth spike) count linearly (soft-L1 loss)."""
    smooth_accel_sigmas_mps2: tuple[float, ...] = (3.0, 1.0, 0.3)
    """Acceleration scales of the repair smoother's motion prior, m/s^2, tried in turn (weakest
    first) until the track is within the bounds or the repair moves it too far."""
    smooth_max_shift_m: float = 3.0
    """The smoother's repair is kept only where it moves few observed states more than this (metres):
    a repair that moves many invents a trajectory (a jump of an identity switch smoothed into a
    drive the vehicle never made); the track is split instead."""
    smooth_max_shift_frac: float = 0.15
    """... along the camera's line of sight, or this share of the state's ground distance to the
    camera where more: three times :attr:`depth_sigma_frac` (monocular depth error grows with the
    range, the bearing is fixed by the image)."""
    depth_sigma_frac: float = 0.05
    """Monocular depth error of a state as a share of its ground distance to the camera (1 sigma): the
    repair smoother holds a state with the noise max(:attr:`smooth_pos_sigma_m`, this * range)."""
    smooth_max_moved_share: float = 0.1
    """Share of a track's observed states (at least one) the smoother may move more than
    :attr:`smooth_max_shift_m` (the depth spikes it absorbs)."""
    predicted_weight: float = 0.2
    """Weight of a predicted (unobserved) state relative to an observed one in the repair smoother."""
    min_track_states: int = 5
    """A split keeps a part only when it has at least this many states; shorter tracks that break the
    bounds are dropped."""
    static_max_speed_mps: float = 0.5
    """A track the refit left 'moving' is taken as static where its net speed (distance between the
    medians of its first and last thirds over the time between them) is below this, m/s, and it has
    at least :attr:`min_track_states` states."""
    detect_static: bool = True
    """Apply :attr:`static_max_speed_mps` (off: only the refit's 'static' tracks are static)."""
    overlap_tolerance_m: float = 0.1
    """Footprint penetration (metres) below which two vehicles count as touching, not overlapping."""
    max_push_m: float = 0.5
    """Overlaps are resolved by pushing the vehicles apart along the ground where each vehicle's part
    of the push is at most this (metres); deeper ones drop the weaker vehicle's overlapping states. A
    push moves a detected vehicle away from where it was seen: longer ones (1 m, or 10% of the range)
    moved more real vehicles off their place than they kept (docs/design.md#physically-plausible-output)."""
    max_push_frac: float = 0.0
    """... or up to this share of the pushed vehicle's ground distance to the camera, where more (0:
    the bound is :attr:`max_push_m` at every range)."""
    shared_push_min_observed: float = 0.5
    """Where both vehicles of an overlap were detected in at least this share of the overlapping
    frames, both move apart (the further one more); else the one detected less gives way alone."""
    push_ramp_s: float = 1.0
    """A push is faded in and out over this many seconds either side, so that it adds no jump."""
    rate_candidates: tuple[float, ...] = (1.0, 2.0, 5.0, 10.0, 12.5, 15.0, 20.0, 24.0, 25.0, 30.0, 50.0, 60.0)
    """Frame rates the wrong-rate check considers, frames per second."""
    rate_check_quantile: float = 0.75
    """The wrong-rate check warns when this quantile of the typical speeds (each track's median speed,
    and the camera's) exceeds :attr:`max_speed_mps` at the given rate."""

    def __post_init__(self) -> None:
        if min(self.max_speed_mps, self.max_accel_mps2, self.max_lateral_accel_mps2, self.min_turn_radius_m,
               self.smooth_pos_sigma_m, *self.smooth_accel_sigmas_mps2) <= 0 or not self.smooth_accel_sigmas_mps2:
            raise ValueError("plausibility bounds and smoother scales must be positive")
        if min(self.depth_sigma_frac, self.smooth_max_shift_frac, self.max_push_frac) < 0:
            raise ValueError("depth_sigma_frac, smooth_max_shift_frac and max_push_frac must not be negative")
        if self.min_track_states < 2:
            raise ValueError("min_track_states must be at least 2")
        if not 0.0 <= self.smooth_max_moved_share <= 1.0 or not self.smooth_max_shift_m > 0:
            raise ValueError("smooth_max_shift_m must be positive and smooth_max_moved_share in [0, 1]")
        if not 0.0 < self.rate_check_quantile <= 1.0:
            raise ValueError("rate_check_quantile must be in (0, 1]")

    def max_yaw_rate(self, speed_mps: np.ndarray) -> np.ndarray:
        """Largest plausible |yaw rate| (rad/s) at each speed (m/s): a kinematic car turns no tighter
        than its turning radius and no harder than its lateral grip."""
        v = np.abs(np.asarray(speed_mps, np.float64))
        turn = np.minimum(v / self.min_turn_radius_m, self.max_lateral_accel_mps2 / np.maximum(v, 1e-6))
        return np.maximum(turn, self.yaw_rate_floor_radps)


@dataclass(frozen=True)
class EgoMotionConfig:
    """Settings of the visual odometry."""

    max_corners: int = 800
    """Corners tracked per frame pair."""
    min_parallax_px: float = 2.0
    """When three quarters of the road corners flow less than this, the camera is taken as standing
    still (not the median: at speed, weakly textured asphalt gives many wrong, short LK tracks)."""
    still_median_px: float = 1.0
    """When half of all tracked corners (road and background) flow less than this, the camera is
    taken as standing still too: undetected moving cars can fill the road band with flowing corners,
    the buildings and trees around them stay put."""
    min_inliers: int = 30
    """Fewer essential-matrix inliers: keep the previous motion (constant velocity) for this frame."""
    ransac_px: float = 1.0
    """Essential-matrix RANSAC threshold, pixels."""
    min_inlier_ratio: float = 0.5
    """Below this fraction of essential-matrix inliers the frame pair is not trusted."""
    ground_min_below_horizon_px: float = 20.0
    """Ground candidates lie at least this far below the horizon row."""
    road_corners: int = 300
    """Extra corners detected in the road band with a low quality level (the road is weakly textured and
    the strongest corners of the frame, on buildings and vehicles, would otherwise crowd it out)."""
    max_heading_dev_deg: float = 20.0
    """Frame pairs whose direction of travel (either sign) is further off the camera's forward axis on
    the ground plane are not trusted (180: no check)."""
    box_dilate: float = 0.15
    """:func:`vehicle_box_mask` grows each detection box by this fraction of its size per side."""
    fb_max_px: float = 1.0
    """Forward-backward LK check: a track whose back-tracked point misses its start by more is dropped
    (motion blur and occlusion edges)."""
    static_band: bool = True
    """Find a static band at the image bottom in each frame pair (the ego vehicle's bonnet or
    dashboard in a dashcam's view, or a car ahead driving at the camera's speed: corners that stand
    still under a road that flows) and track corners only above it (:meth:`EgoMotion._static_band`)."""
    static_band_max_frac: float = 0.2
    """The static band lies within this bottom fraction of the image (a bonnet, not a road)."""
    static_band_min_frac: float = 0.03
    """... and is at least this fraction of the image tall: corners in the last few rows cannot
    follow the road out of the image and look static on any driving camera."""
    bounds: PlausibilityConfig = PlausibilityConfig()
    """The camera rides on a vehicle, which obeys the export check's bounds: a frame pair whose speed
    differs from the previous pair's by more than ``max_accel_mps2`` times the frame interval is
    clamped to it, and one that turns faster than ``max_yaw_rate`` allows at that speed is not
    trusted (the previous pair's motion is kept). A near-zero baseline or a view full of traffic gives
    steps of any length and turn: on a generated stop-and-go clip one pair's scale was 4x the truth
    and its rotation 19 degrees, and constant velocity carried both on for four frames. Needs the
    frame times (``EgoMotion.update``'s ``time_s``)."""
    reverse: bool = False
    """Accept frame pairs that drive backwards. Off: a backward direction of travel is the sign
    ambiguity of a baseline lost in image noise (a stopping car), taken as standing still."""
    bundle: bool = False
    """Refine each new pose by the sliding-window bundle adjustment of :mod:`tracking.bundle` (corner
    landmarks over several frames, road corners on the road plane, the camera height over it, the road
    plane per frame), started from the frame-to-frame motion above."""


EGO_DEFAULT = EgoMotionConfig()
"""The odometry's settings when none are given."""
