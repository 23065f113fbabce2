"""Typed configuration of the pose and shape fitting, with named presets (the paper's ablation)."""

from __future__ import annotations

from dataclasses import dataclass, replace


@dataclass(frozen=True)
class FitConfig:
    """How one vehicle is fitted. Energy terms are normalised so that a misalignment of about 2% of
    the box diagonal costs about 1 in Ec and in Es; the paper's weights then apply as they are."""

    use_type_prior: bool = True
    """(B) start from, and regularise towards, the predicted type's mean shape (else the mean model)."""
    use_position: bool = True
    """(C) start PnP from the predicted initial position when the dense result carries one."""
    optimize: bool = True
    """Refine after PnP (False = initialisation only, rows A/A+B/A+B+C): first a joint robust
    least-squares solve of pose and shape on Ec + Er + priors, then the silhouette alternation."""
    use_silhouette: bool = True
    """Run the rigid/shape alternation with Es after the least-squares solve."""
    lambda_c: float = 1.0
    """Weight of Ec, the dense reprojection term (paper: 1.0)."""
    lambda_s: float = 1.0
    """Weight of Es, the part-level silhouette term (paper: 1.0)."""
    lambda_r: float = 0.5
    """Weight of Er, the smoothness term (paper: 0.5)."""
    lambda_type: float = 0.05
    """Weight of the type prior on shape coefficients (Mahalanobis distance to the type mean)."""
    alternations: int = 3
    """Rigid-step / shape-step rounds."""
    lbfgs_iters: int = 12
    """L-BFGS iterations per step."""
    max_correspondences: int = 500
    """Dense correspondences used per vehicle (uniformly subsampled)."""
    min_correspondences: int = 12
    """Fewer valid correspondences than this: the vehicle is not fitted."""
    evidence_points: int = 40
    """Correspondences kept with each fit (``VehicleFit.samples``, spread over the parts) for the
    track-level refit's reprojection terms; 0 keeps none."""
    ransac_reproj_frac: float = 0.03
    """PnP-RANSAC inlier threshold as a fraction of the box diagonal."""
    ransac_iters: int = 200
    huber_delta: float = 1.0
    """Huber threshold of Ec residuals, in normalised units (2% of the box diagonal)."""
    sigma_px: float = 0.1
    """Soft-rasteriser edge softness, in silhouette-grid cells."""
    silhouette_grid: int = 24
    """Es compares silhouettes on a grid this size over the dense region (the dense map is
    subsampled to it): a 24 x 24 grid keeps the soft rasteriser at about ten thousand pixel-face
    pairs per vehicle."""
    gamma: float = 0.02
    """Soft z-buffer temperature (normalised depth)."""
    ground_weight: float = 1.0
    """Weight of the ground-plane prior (ground contact and up axis) when a ground plane is given; 0 = off."""
    ground_sigma_m: float = 0.1
    """Std of the ground contact at the camera, metres (the bottom centre's distance from the plane)."""
    ground_pitch_sigma_rad: float = 0.015
    """Uncertainty of the given plane's tilt (about 0.9 degrees: a camera height and pitch given by a
    user, or the road's own slope): the contact std grows by this times the vehicle's distance, so the
    ground decides a near vehicle's depth and the size prior and correspondences a far one's."""
    use_prior_pose: bool = True
    """With an external pose prior (a track's prediction), also start PnP refinement from its whole
    pose (rotation included) and keep it when it explains the correspondences about as well."""
    prior_margin: float = 0.25
    """How much worse (relative median error, and inlier count) the prior's pose may be and still win."""
    size_source: str | None = None
    """Metric size prior on the fitted length, width, height (perceive.fitting.size_priors): 'kitti'
    (real vehicles), 'model' (the CAD library the synthetic data is rendered from) or None (off).
    It belongs to the data, not to a preset: :func:`fit_config` gives a preset with the data's."""
    lambda_size: float = 0.3
    """Weight of the size prior: cost per squared standard deviation, summed over l, w, h."""
    tight_boxes: bool = True
    """Report (and fit to) the instance mask's box where the mask is confident (perceive.fitting.boxes)."""
    lambda_box: float = 0.05
    """Weight of the 2D-box term: the projected model's extreme points on the box edges (residuals in
    2% of the box diagonal, Huber), each edge weighted by its reliability; 0 = off."""
    box_huber_delta: float = 2.0
    """Huber threshold of the box residuals (2%-of-diagonal units)."""
    yaw_hypotheses: bool = True
    """Also refine the PnP pose turned by 180 and +-90 degrees about the vehicle's up axis and keep
    the one of lowest energy plus part-layout inconsistency (noisy part maps flip or turn PnP)."""
    lambda_layout: float = 2.0
    """Weight of the part-layout inconsistency in choosing a hypothesis: the share of correspondences
    whose surface point faces away from the camera under that pose (a front panel seen from behind)."""
    hypothesis_points: int = 80
    """Correspondences (a fixed subsample) each hypothesis is refined and scored on."""
    hypothesis_iterations: int = 5
    hypothesis_margin: float = 0.5
    """How much lower (energy units) a turned pose's score must be than PnP's to replace it."""
    hypothesis_skip_inliers: float = 0.9
    """The turned poses are not tried when PnP's inlier share is at least this and at most 5% of its
    correspondences face away from the camera (an unambiguous pose)."""
    """Levenberg-Marquardt iterations per hypothesis (the chosen one is then refined fully)."""
    score_mode: str = "fit"
    """Vehicle confidence (the KITTI score): 'fit' (detector score with the fit's quality: residuals,
    box agreement, size prior), 'legacy' (the former mix of score, inliers and Ec) or 'detector'."""


PRESETS: dict[str, FitConfig] = {
    "A": FitConfig(use_type_prior=False, use_position=False, optimize=False),
    "A+B": FitConfig(use_type_prior=True, use_position=False, optimize=False),
    "A+B+C": FitConfig(use_type_prior=True, use_position=True, optimize=False),
    "lm": FitConfig(use_silhouette=False),
    "joint": FitConfig(),
    "fast": FitConfig(alternations=1, lbfgs_iters=6, max_correspondences=300, hypothesis_points=60,
                      hypothesis_iterations=3),
}


def fit_config(preset: str, size_source: str | None) -> FitConfig:
    """The values of fitting preset ``preset`` (:data:`PRESETS`) with the data's metric size prior
    ``size_source`` (see :attr:`FitConfig.size_source`); InputError for an unknown name."""
    try:
        return replace(PRESETS[preset], size_source=size_source)
    except KeyError:
        from core.errors import InputError

        raise InputError(f"unknown fitting preset {preset!r}; choose one of {', '.join(PRESETS)}") from None
