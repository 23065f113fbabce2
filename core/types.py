"""Typed containers passed between the stages, and the conventions every stage follows.

Data flows one way: ``perceive`` -> ``tracking`` -> ``assets_out`` -> ``scenes``. Each stage
boundary has one frozen dataclass here; arrays between stages are numpy (never torch tensors).
The same, with the other stages and pictures: docs/design.md#stage-boundary-types and
docs/design.md#conventions.

Conventions (written once, here)
--------------------------------
Camera frame (OpenCV)::

               z (forward, optical axis)
              /
             /
            o------> x (right)
            |
            |
            v y (down)

    Units are metres. Pixel coordinates (u, v): u to the right, v down, and the centre of the
    pixel in column c, row r is at (u, v) = (c, r), as in OpenCV (so ``cx`` is near
    ``(width - 1) / 2``).

World frame: Z up, metres, right-handed. Where the camera defines it (first frame of a video),
the world origin lies on the ground plane below the first camera centre, X along the first
camera's forward direction projected on the ground, Y to its left.

Vehicle (object) frame::

                  z (up)
                  |   x (forward, towards the front bumper)
                  |  /
                  | /
      y (left) <--o          origin: centre of the bottom face of the vehicle's 3D box
                                     (the ground contact plane), metres

    Length is along x, width along y, height along z.

KITTI boxes (bottom centre in the rectified camera frame, ``ry`` rotation about camera y, length
along the object's x when ``ry = 0`` points along camera x) are converted at the I/O edge only.

Transforms are 4x4 float64 homogeneous matrices named ``T_a_from_b``: ``p_a = T_a_from_b @ p_b``.
Rotations inside the code are 3x3 matrices or quaternions in **xyzw** order (scipy's order).
Conversion to USD (``Gf.Quatf(w, x, y, z)``) or glTF (Y-up) happens only in ``assets_out`` and
``scenes``.

Images are RGB uint8 arrays of shape (H, W, 3) inside the code; OpenCV's BGR is converted at the
edge (reading and writing files). Label maps are (H, W) integer arrays.

UV coordinates are in [0, 1] with the origin at the **top-left** of the texture atlas image, u to
the right and v down (texel ``(row, col) = (v * H, u * W)``), which is glTF's convention. USD's
``st`` has t up: ``st = (u, 1 - v)``, converted in ``assets_out``.

Parts: 18 parts named in :data:`PART_NAMES`. In meshes a face's part is an index into
:data:`PART_NAMES` (0..17); in per-pixel label maps the part id is that index + 1 and 0 is
background (19 classes).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

PART_NAMES: tuple[str, ...] = (
    "front_face",
    "hood",
    "front_windshield",
    "roof",
    "rear_windshield",
    "trunk",
    "rear_face",
    "left_front_fender",
    "right_front_fender",
    "left_doors",
    "right_doors",
    "left_rear_quarter",
    "right_rear_quarter",
    "chassis",
    "wheel_front_left",
    "wheel_front_right",
    "wheel_rear_left",
    "wheel_rear_right",
)
"""The 18 vehicle parts (paper §4: integral, universal, unique). Index = mesh part id."""

NUM_PARTS = len(PART_NAMES)
NUM_PART_CLASSES = NUM_PARTS + 1
"""Per-pixel part classes: 0 background, 1..18 = PART_NAMES index + 1."""

VEHICLE_TYPES: tuple[str, ...] = ("coupe", "hatchback", "notchback", "suv", "mpv", "pickup", "van")
"""Vehicle types: the paper's five plus pickup and van."""

VEHICLE_CLASSES: tuple[str, ...] = ("car", "van", "truck", "bus")
"""Vehicle classes of the exports' semantic labels. Cars and vans follow from the body type; trucks
and buses are classes of their own (``Track.vehicle_class``)."""

VEHICLE_TEMPLATES: tuple[str, ...] = ("car", "box_truck", "tanker", "bus")
"""Templates a vehicle is fitted with: the car template (all seven body types, one PCA shape space)
and the heavy ones (``perceive.vehicle_model.heavy``), which share its topology, parts and atlas.
A fit's ``shape_coeffs`` are coefficients of its template's shape space."""


def _frozen_array(a: np.ndarray | None, dtype=None) -> np.ndarray | None:
    """Copy-free read-only view so a frozen dataclass is frozen all the way down."""
    if a is None:
        return None
    arr = np.asarray(a, dtype=dtype)
    if arr.flags.writeable:
        arr = arr.view()
        arr.flags.writeable = False
    return arr


def _freeze_fields(obj, names_dtypes: dict[str, object]) -> None:
    for name, dtype in names_dtypes.items():
        object.__setattr__(obj, name, _frozen_array(getattr(obj, name), dtype))


# --------------------------------------------------------------------------------------------
# Ground
# --------------------------------------------------------------------------------------------


class GroundPlane(NamedTuple):
    """The road plane in the camera frame: the points X on it satisfy ``normal @ X + offset == 0``.

    A named tuple rather than a dataclass so that ``n, d = plane`` and ``plane[0]`` keep working where
    the fitting maths takes the pair apart."""

    normal: np.ndarray
    """(3,) float64 unit normal of the ground, camera frame, pointing up (to the camera's side)."""
    offset: float
    """Metres: the camera centre's height above the plane (positive for a camera over the road)."""


# --------------------------------------------------------------------------------------------
# Camera and frames
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole camera with optional OpenCV distortion."""

    fx: float
    """Focal length along x, pixels."""
    fy: float
    """Focal length along y, pixels."""
    cx: float
    """Principal point x, pixels (pixel-centre convention of OpenCV)."""
    cy: float
    """Principal point y, pixels."""
    width: int
    """Image width, pixels."""
    height: int
    """Image height, pixels."""
    dist: tuple[float, ...] | None = None
    """OpenCV distortion coefficients (k1, k2, p1, p2[, k3, ...]); None for an undistorted image."""

    def __post_init__(self) -> None:
        for name in ("fx", "fy", "cx", "cy"):
            object.__setattr__(self, name, float(getattr(self, name)))
        for name in ("width", "height"):
            object.__setattr__(self, name, int(getattr(self, name)))
        if not (self.fx > 0 and self.fy > 0):
            raise ValueError(f"focal lengths must be positive, got fx={self.fx}, fy={self.fy}")
        if not (self.width > 0 and self.height > 0):
            raise ValueError(f"image size must be positive, got {self.width}x{self.height}")
        if self.dist is not None:
            object.__setattr__(self, "dist", tuple(float(d) for d in self.dist))
            if not any(self.dist):
                object.__setattr__(self, "dist", None)

    @property
    def K(self) -> np.ndarray:
        """(3, 3) float64 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return (self.width, self.height)

    @property
    def hfov_deg(self) -> float:
        """Horizontal field of view, degrees."""
        return float(np.degrees(2.0 * np.arctan(self.width / (2.0 * self.fx))))


@dataclass(frozen=True)
class Frame:
    """One image of the input stream."""

    index: int
    """Index of the frame in its source (video frame number or position in the folder), from 0."""
    time_s: float
    """Timestamp in seconds from the start of the source (index / fps for video)."""
    image: np.ndarray
    """(H, W, 3) uint8 RGB."""
    camera: CameraIntrinsics
    """Intrinsics of this image (already undistorted when the source had distortion)."""

    def __post_init__(self) -> None:
        _freeze_fields(self, {"image": np.uint8})
        if self.image.ndim != 3 or self.image.shape[2] != 3:
            raise ValueError(f"frame image must be HxWx3, got shape {self.image.shape}")


# --------------------------------------------------------------------------------------------
# Vehicle model geometry
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class VehicleMesh:
    """A triangle mesh with the template's topology: part labels and a UV atlas."""

    vertices: np.ndarray
    """(V, 3) float32, vehicle frame, metres."""
    faces: np.ndarray
    """(F, 3) int32 vertex indices, counter-clockwise seen from outside (outward normals)."""
    face_part: np.ndarray
    """(F,) int16 part index into PART_NAMES (0..17)."""
    uv: np.ndarray
    """(U, 2) float32 atlas coordinates in [0, 1], origin top-left, v down."""
    uv_faces: np.ndarray
    """(F, 3) int32 indices into ``uv`` per face corner (charts are cut at part seams)."""

    def __post_init__(self) -> None:
        _freeze_fields(
            self,
            {"vertices": np.float32, "faces": np.int32, "face_part": np.int16, "uv": np.float32,
             "uv_faces": np.int32},
        )
        f = len(self.faces)
        if self.faces.shape != (f, 3) or self.uv_faces.shape != (f, 3) or self.face_part.shape != (f,):
            raise ValueError("faces, uv_faces and face_part must describe the same faces")

    @property
    def part_names(self) -> tuple[str, ...]:
        return PART_NAMES


# --------------------------------------------------------------------------------------------
# Perception: detection -> dense correspondences -> fit -> texture
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Detection:
    """A 2D vehicle detection."""

    box_xyxy: np.ndarray
    """(4,) float32 (x1, y1, x2, y2), image pixels."""
    score: float
    """Confidence in [0, 1]."""
    label: str
    """Detector class name: 'car', 'bus' or 'truck'."""
    detector: str
    """Backend that produced it ('ssd-mobilenet', 'permo', 'gt')."""

    def __post_init__(self) -> None:
        _freeze_fields(self, {"box_xyxy": np.float32})


@dataclass(frozen=True)
class DenseCorrespondence:
    """Decoded per-box output of the dense head (the raw network tensors stay in ``perceive``)."""

    detection: Detection
    """The box this was computed for."""
    box_xyxy: np.ndarray
    """(4,) float32 image region (x1, y1, x2, y2) the maps below cover: the detection box padded
    to a square. The maps are an (h, w) grid over it; cell (i, j) is centred on image pixel
    coordinates (x1 + (x2 - x1) (j + 0.5) / w, y1 + (y2 - y1) (i + 0.5) / h)."""
    mask: np.ndarray
    """(h, w) bool instance mask of this vehicle."""
    part: np.ndarray
    """(h, w) uint8 part class per cell (0 background, 1..18 = PART_NAMES index + 1)."""
    uv: np.ndarray
    """(h, w, 2) float32 atlas UV of the cell in its part's chart; NaN off the vehicle."""
    type_probs: np.ndarray
    """(7,) float32 probabilities over VEHICLE_TYPES."""
    position_cam: np.ndarray | None = None
    """(3,) float64 initial 3D position of the vehicle-frame origin, camera frame, metres."""

    def __post_init__(self) -> None:
        _freeze_fields(
            self,
            {"box_xyxy": np.float32, "mask": bool, "part": np.uint8, "uv": np.float32,
             "type_probs": np.float32, "position_cam": np.float64},
        )

    @property
    def vehicle_type(self) -> str:
        return VEHICLE_TYPES[int(np.argmax(self.type_probs))]

    def image_cells(self, height: int, width: int):
        """Map cell of every image pixel the region covers, for painting maps into an image.

        Returns (rows, cols, cell_rows, cell_cols): image slices and, for each covered pixel, the
        index of the map cell containing it (``cell_rows[:, None], cell_cols[None, :]`` indexing);
        None when the region lies outside the image.
        """
        x1, y1, x2, y2 = (float(v) for v in self.box_xyxy)
        h, w = self.mask.shape
        c0, c1 = max(0, int(np.floor(x1))), min(width, int(np.ceil(x2)) + 1)
        r0, r1 = max(0, int(np.floor(y1))), min(height, int(np.ceil(y2)) + 1)
        if c1 <= c0 or r1 <= r0:
            return None
        # Pixel centre u lies in cell floor((u - x1) / (x2 - x1) * w) (cell j spans [x1 + j dx, x1 + (j+1) dx));
        # pixels whose centre falls outside every cell are left out.
        us, vs = np.arange(c0, c1), np.arange(r0, r1)
        cols = np.floor((us - x1) / max(x2 - x1, 1e-9) * w).astype(np.int64)
        rows = np.floor((vs - y1) / max(y2 - y1, 1e-9) * h).astype(np.int64)
        okc, okr = (cols >= 0) & (cols < w), (rows >= 0) & (rows < h)
        if not okc.any() or not okr.any():
            return None
        c0, c1 = int(us[okc][0]), int(us[okc][-1]) + 1
        r0, r1 = int(vs[okr][0]), int(vs[okr][-1]) + 1
        return slice(r0, r1), slice(c0, c1), rows[okr], cols[okc]

    def cell_centres(self) -> np.ndarray:
        """(h, w, 2) float64 image pixel coordinates (u, v) of every map cell's centre."""
        h, w = self.mask.shape
        x1, y1, x2, y2 = (float(c) for c in self.box_xyxy)
        us = x1 + (x2 - x1) * (np.arange(w) + 0.5) / w
        vs = y1 + (y2 - y1) * (np.arange(h) + 0.5) / h
        return np.stack(np.meshgrid(us, vs), axis=-1)


@dataclass(frozen=True)
class YawChoice:
    """Which yaw hypothesis the fit kept (PnP's pose or its turns about the vehicle's up axis)."""

    turn: int
    """0 PnP's pose, 1 turned by 180 degrees, 2 by +90, 3 by -90; -1 when no turn gave a finite score."""
    margin: float | None = None
    """Score of the second best hypothesis minus the best's (energy units); None with ``turn`` -1."""


@dataclass(frozen=True)
class LmTerms:
    """The Levenberg-Marquardt solve's final terms (:func:`perceive.fitting.lm.solve`)."""

    ec: float
    """Ec: mean Huber reprojection energy of the correspondences, unweighted (2%-of-diagonal units)."""
    cost: float
    """The whole weighted cost the solve minimised."""
    converged: bool
    """The cost stopped falling (not merely out of iterations) and the result is finite."""
    esize: float | None = None
    """Size-prior term (squared z-scores of length, width, height); None when the prior is off."""
    ebox: float | None = None
    """Mean Huber 2D-box edge term; None when the box term is off."""


@dataclass(frozen=True)
class EnergyTerms:
    """The silhouette alternation's final energy (:class:`perceive.fitting.optimize.Energy`), unitless."""

    ec: float
    """Ec: mean Huber reprojection energy."""
    es: float
    """Es: soft part-silhouette difference."""
    er: float
    """Er: Laplacian shape regulariser."""
    etype: float
    """Type prior: mean squared z-score of the shape coefficients."""
    eprior: float
    """Ground and external pose priors."""
    esize: float
    """Size prior."""
    e: float
    """The weighted total."""


@dataclass(frozen=True)
class FitDiagnostics:
    """How a vehicle's fit went, stage by stage (None: the stage did not run)."""

    pnp_median_px: float
    """Median reprojection error of the PnP initialisation's inliers, pixels."""
    inlier_ratio: float
    """Share of the correspondences PnP kept as inliers, in [0, 1]."""
    yaw: YawChoice | None = None
    lm: LmTerms | None = None
    layout_inconsistency: float | None = None
    """Share of the part layout seen from behind (back-facing) at the final pose, in [0, 1]."""
    silhouette: EnergyTerms | None = None

    @property
    def ec(self) -> float | None:
        """The final reprojection energy Ec: the last solve's that ran, None before any solve."""
        if self.silhouette is not None:
            return self.silhouette.ec
        return None if self.lm is None else self.lm.ec

    @property
    def converged(self) -> bool:
        """Whether the least-squares solve converged (True where none ran)."""
        return self.lm is None or self.lm.converged

    def as_dict(self) -> dict[str, float]:
        """The flat record of the result files (``residuals``): ``pnp_median_px``, ``inlier_ratio``,
        ``hypothesis``, ``hypothesis_margin``, ``Ec``, ``E_lm``, ``converged`` (1.0/0.0), ``Esize``,
        ``Ebox``, ``layout_inconsistency``, then the silhouette step's ``Es``, ``Er``, ``Etype``,
        ``Eprior``, ``E``; a stage's later value (Ec, Esize) replaces the earlier one in place."""
        out = {"pnp_median_px": float(self.pnp_median_px), "inlier_ratio": float(self.inlier_ratio)}
        if self.yaw is not None:
            out["hypothesis"] = float(self.yaw.turn)
            if self.yaw.margin is not None:
                out["hypothesis_margin"] = float(self.yaw.margin)
        if self.lm is not None:
            out.update(Ec=float(self.lm.ec), E_lm=float(self.lm.cost), converged=float(self.lm.converged))
            if self.lm.esize is not None:
                out["Esize"] = float(self.lm.esize)
            if self.lm.ebox is not None:
                out["Ebox"] = float(self.lm.ebox)
        if self.layout_inconsistency is not None:
            out["layout_inconsistency"] = float(self.layout_inconsistency)
        if self.silhouette is not None:
            e = self.silhouette
            out.update(Ec=e.ec, Es=e.es, Er=e.er, Etype=e.etype, Eprior=e.eprior, Esize=e.esize, E=e.e)
        return out


@dataclass(frozen=True)
class SurfaceSamples:
    """A few of a fit's dense correspondences, kept for the track-level refit: image pixels tied to
    points of the vehicle's surface (face and barycentric coordinates in the fit's template)."""

    pixels: np.ndarray
    """(N, 2) float32 image pixel (u, v) of each sample (module-docstring pixel convention)."""
    points_vehicle: np.ndarray
    """(N, 3) float32 the matching point on the fitted mesh, vehicle frame, metres."""
    faces: np.ndarray
    """(N,) int32 face of the fit's template mesh the point lies on."""
    bary: np.ndarray
    """(N, 3) float32 barycentric coordinates of the point in that face."""

    def __post_init__(self) -> None:
        _freeze_fields(self, {"pixels": np.float32, "points_vehicle": np.float32, "faces": np.int32,
                              "bary": np.float32})
        n = len(self.faces)
        if self.pixels.shape != (n, 2) or self.points_vehicle.shape != (n, 3) or self.bary.shape != (n, 3):
            raise ValueError("surface samples need (N, 2) pixels, (N, 3) points and barycentrics, (N,) faces")
        if not (np.all(np.isfinite(self.pixels)) and np.all(np.isfinite(self.points_vehicle))):
            raise ValueError("surface samples must be finite")

    def __len__(self) -> int:
        return len(self.faces)


@dataclass(frozen=True)
class VehicleFit:
    """Pose and shape of one vehicle fitted in one image."""

    T_cam_from_vehicle: np.ndarray
    """(4, 4) float64 rigid transform, vehicle frame -> camera frame."""
    shape_coeffs: np.ndarray
    """(r,) float32 PCA coefficients s (paper eq. 2), in units of standard deviations."""
    dimensions_lwh: np.ndarray
    """(3,) float32 length, width, height of the fitted mesh's 3D box, metres."""
    vehicle_type: str
    """One of VEHICLE_TYPES."""
    mesh: VehicleMesh
    """Fitted mesh in the vehicle frame (template topology)."""
    confidence: float
    """In [0, 1]: detection score combined with fit quality."""
    residuals: FitDiagnostics | None = None
    """How the fit went (PnP, yaw choice, solves and their energy terms); None for a pose not fitted
    by :class:`perceive.fitting.fit.Fitter` (e.g. from labels)."""
    detection: Detection | None = None
    """The 2D detection this fit came from."""
    template: str = "car"
    """One of VEHICLE_TEMPLATES: the template (and shape space) the fit used."""
    samples: SurfaceSamples | None = None
    """A few (tens) of the correspondences the fit was solved on, spread over the parts; None for a
    pose not fitted from correspondences."""

    def __post_init__(self) -> None:
        _freeze_fields(self, {"T_cam_from_vehicle": np.float64, "shape_coeffs": np.float32,
                              "dimensions_lwh": np.float32})
        if self.vehicle_type not in VEHICLE_TYPES:
            raise ValueError(f"unknown vehicle type {self.vehicle_type!r}")
        if self.template not in VEHICLE_TEMPLATES:
            raise ValueError(f"unknown template {self.template!r}; expected one of {VEHICLE_TEMPLATES}")


@dataclass(frozen=True)
class VehicleTexture:
    """A vehicle's texture atlas and how much of it was observed."""

    atlas: np.ndarray
    """(Ht, Wt, 3) uint8 RGB texture atlas in the template's UV layout."""
    confidence: np.ndarray
    """(Ht, Wt) float32 in [0, 1]: 1 observed head-on, 0 filled from the prior."""
    source: np.ndarray
    """(Ht, Wt) uint8 stage that filled each texel: 0 empty, 1 visible, 2 part, 3 symmetric, 4 prior."""

    def __post_init__(self) -> None:
        _freeze_fields(self, {"atlas": np.uint8, "confidence": np.float32, "source": np.uint8})


@dataclass(frozen=True)
class TexturedVehicle:
    """A fitted vehicle with its texture."""

    fit: VehicleFit
    texture: VehicleTexture | None
    """None when texturing was switched off."""


@dataclass(frozen=True)
class FramePerception:
    """Everything perception found in one frame: the input to tracking."""

    frame_index: int
    """Frame.index of the source frame."""
    time_s: float
    """Frame.time_s."""
    camera: CameraIntrinsics
    """Intrinsics the fits were made with."""
    vehicles: tuple[TexturedVehicle, ...]
    """One entry per reconstructed vehicle, in detection-score order."""
    T_world_from_cam: np.ndarray | None = None
    """(4, 4) float64 camera pose in the world frame if ego-motion is known, else None."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "vehicles", tuple(self.vehicles))
        _freeze_fields(self, {"T_world_from_cam": np.float64})


# --------------------------------------------------------------------------------------------
# Tracking -> assets -> scenes
# --------------------------------------------------------------------------------------------


MOTION_MODELS = ("static", "moving")
"""Motion model of a track: parked or standing still for the whole track, or moving."""


@dataclass(frozen=True)
class Track:
    """One vehicle followed over time, in the world frame."""

    track_id: int
    """Unique, from 1."""
    frame_indices: np.ndarray
    """(K,) int64 frame indices where the track has a state, increasing."""
    times_s: np.ndarray
    """(K,) float64 timestamps, seconds."""
    translations: np.ndarray
    """(K, 3) float64 vehicle-frame origin in the world frame, metres."""
    quaternions_xyzw: np.ndarray
    """(K, 4) float64 rotation world <- vehicle, xyzw, unit norm."""
    observed: np.ndarray
    """(K,) bool: True where a detection was associated, False where the state is predicted."""
    vehicle_type: str
    """One of VEHICLE_TYPES (majority over the track)."""
    shape_coeffs: np.ndarray
    """(r,) float32 fused PCA coefficients, one shape for the whole track."""
    dimensions_lwh: np.ndarray
    """(3,) float32 length, width, height, metres."""
    mesh: VehicleMesh
    """Fused mesh, vehicle frame."""
    texture: VehicleTexture | None
    """Fused texture, or None."""
    confidence: float
    """In [0, 1]."""
    motion: str = "moving"
    """MOTION_MODELS: 'static' (one world pose for the whole track) or 'moving' (poses tied by a
    vehicle motion model); chosen per track from the evidence by the track-level refit."""
    vehicle_class: str | None = None
    """One of VEHICLE_CLASSES where the class is not the body type's (a truck or a bus reconstructed
    with the nearest body type); None: the body type's class (van for ``van``, car for the others)."""
    template: str = "car"
    """One of VEHICLE_TEMPLATES: the template whose shape space ``shape_coeffs`` belong to."""

    def __post_init__(self) -> None:
        if self.template not in VEHICLE_TEMPLATES:
            raise ValueError(f"unknown template {self.template!r}; expected one of {VEHICLE_TEMPLATES}")
        if self.vehicle_class is not None and self.vehicle_class not in VEHICLE_CLASSES:
            raise ValueError(f"unknown vehicle class {self.vehicle_class!r}; expected one of {VEHICLE_CLASSES}")
        if self.motion not in MOTION_MODELS:
            raise ValueError(f"unknown motion model {self.motion!r}; expected one of {MOTION_MODELS}")
        _freeze_fields(self, {"frame_indices": np.int64, "times_s": np.float64, "translations": np.float64,
                              "quaternions_xyzw": np.float64, "observed": bool, "shape_coeffs": np.float32,
                              "dimensions_lwh": np.float32})
        k = len(self.frame_indices)
        if (self.times_s.shape != (k,) or self.translations.shape != (k, 3)
                or self.quaternions_xyzw.shape != (k, 4) or self.observed.shape != (k,)):
            raise ValueError("track arrays must all have one row per frame index")
        if k > 1 and np.any(np.diff(self.frame_indices) <= 0):
            raise ValueError("track frame indices must be strictly increasing")
        if self.vehicle_type not in VEHICLE_TYPES:
            raise ValueError(f"unknown vehicle type {self.vehicle_type!r}")


@dataclass(frozen=True)
class SceneAsset:
    """A vehicle asset written to disk (one per track)."""

    track_id: int
    """Track.track_id."""
    glb_path: str
    """Path of the .glb asset, relative to the scene file's folder."""
    usd_path: str
    """Path of the .usd asset, relative to the scene file's folder."""


LANE_WIDTH_RANGE_M: tuple[float, float] = (2.0, 5.5)
"""Lane widths a measurement may give, metres (narrow urban lanes to wide motorway ones)."""


@dataclass(frozen=True)
class LaneEstimate:
    """The lanes seen in a video (``perceive.lanes``): painted lines found on the road over many
    frames, in the camera's road frame (lateral offset t on the road plane, positive to the camera's
    left, measured where the line passes the camera; the camera drives along its lane, so the offsets
    hold over a moving capture)."""

    width_m: float
    """Lane width, metres: the spacing of the lane lines (in :data:`LANE_WIDTH_RANGE_M`)."""
    line_offsets_m: np.ndarray
    """(L,) float64 lateral offsets of the lane lines found, metres, t to the left of the camera,
    increasing; L >= 2."""
    line_support: np.ndarray
    """(L,) float64 per line: the mean share of the examined road rows on which it was found, [0, 1]."""
    lanes_left: int
    """Lanes seen left of the camera's lane (between lines found), >= 0."""
    lanes_right: int
    """Lanes seen right of the camera's lane, >= 0."""
    camera_lane_m: tuple[float, float]
    """(t_right, t_left): offsets of the camera lane's two lines, metres (t_right < 0 < t_left
    where the camera is inside its lane)."""
    frames: int
    """Frames examined."""
    frames_with_lines: int
    """Frames in which at least two of the lines were found where the estimate puts them."""
    confidence: float
    """[0, 1]: ``frames_with_lines / frames`` times the share of the line evidence the lane spacing
    explains; below ``RoadConfig.min_lane_confidence`` the road keeps its default width."""

    def __post_init__(self) -> None:
        _freeze_fields(self, {"line_offsets_m": np.float64, "line_support": np.float64})
        lo, hi = LANE_WIDTH_RANGE_M
        if not (np.isfinite(self.width_m) and lo <= self.width_m <= hi):
            raise ValueError(f"lane width {self.width_m!r} m is outside {lo}-{hi} m")
        if self.line_offsets_m.shape != self.line_support.shape or self.line_offsets_m.ndim != 1:
            raise ValueError("line_offsets_m and line_support must be (L,) arrays of one length")
        if not (np.all(np.isfinite(self.line_offsets_m)) and np.all(np.diff(self.line_offsets_m) > 0)):
            raise ValueError("line_offsets_m must be finite and increasing")
        if not 0.0 <= self.confidence <= 1.0 or min(self.lanes_left, self.lanes_right) < 0:
            raise ValueError("lane confidence must be in [0, 1] and lane counts >= 0")


@dataclass(frozen=True)
class TrafficScene:
    """A captured traffic scene: the input of the exporters."""

    fps: float
    """Frames per second of the source; time code = frame index."""
    frame_indices: np.ndarray
    """(N,) int64 frame indices covered, increasing."""
    camera: CameraIntrinsics
    """Intrinsics of the recording camera."""
    T_world_from_cam: np.ndarray
    """(N, 4, 4) float64 camera pose per frame index (constant for a static camera)."""
    tracks: tuple[Track, ...]
    """All tracks."""
    ground_z: float = 0.0
    """Height of the ground plane (z = ground_z) in the world frame, metres."""
    source: str = ""
    """Human-readable description of the input (file name)."""
    lanes: LaneEstimate | None = None
    """The lanes seen in the video (None: not measured or no lane lines found)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "tracks", tuple(self.tracks))
        _freeze_fields(self, {"frame_indices": np.int64, "T_world_from_cam": np.float64})
        n = len(self.frame_indices)
        if self.T_world_from_cam.shape != (n, 4, 4):
            raise ValueError("T_world_from_cam must hold one 4x4 pose per frame index")
        if self.fps <= 0:
            raise ValueError("fps must be positive")


@dataclass(frozen=True)
class VehicleEvidence:
    """What one frame saw of one vehicle, kept for the track-level refit (``tracking.refit``).

    Filled by the capture from the frame's fit; the refit uses the fitted pose with a range-dependent
    uncertainty (a monocular depth is good to about 10 %), the 2D box against the projection of the
    vehicle's 3D box, the frame's road plane for the ground contact and the fit's dense
    correspondences (reprojected from the track's one shape)."""

    frame_index: int
    """Frame.index of the frame."""
    time_s: float
    """Frame.time_s, seconds."""
    camera: CameraIntrinsics
    """Intrinsics of the frame."""
    T_world_from_cam: np.ndarray
    """(4, 4) float64 camera pose in the world frame at this frame."""
    T_cam_from_vehicle: np.ndarray
    """(4, 4) float64 the single-frame fit's vehicle pose, camera frame."""
    ground_normal_cam: np.ndarray
    """(3,) float64 unit normal of this frame's road plane in the camera frame, pointing up
    (:class:`GroundPlane`)."""
    ground_offset_m: float
    """Metres: the camera centre's height over this frame's road plane (``normal @ X + offset == 0``)."""
    box_xyxy: np.ndarray | None = None
    """(4,) float32 detection box (x1, y1, x2, y2), image pixels, or None."""
    confidence: float = 1.0
    """In [0, 1]: the fit's confidence (weights the frame's terms)."""
    samples: SurfaceSamples | None = None
    """The fit's dense correspondences (:attr:`VehicleFit.samples`): pixels of this frame, surface
    points in the vehicle frame; None where the fit kept none."""
    template: str = "car"
    """VEHICLE_TEMPLATES: the template whose faces ``samples`` index."""

    def __post_init__(self) -> None:
        _freeze_fields(self, {"T_world_from_cam": np.float64, "T_cam_from_vehicle": np.float64,
                              "ground_normal_cam": np.float64, "box_xyxy": np.float32})
        if self.T_world_from_cam.shape != (4, 4) or self.T_cam_from_vehicle.shape != (4, 4):
            raise ValueError("evidence poses must be 4x4")
        if self.ground_normal_cam.shape != (3,):
            raise ValueError("ground_normal_cam must have shape (3,)")
        object.__setattr__(self, "ground_offset_m", float(self.ground_offset_m))
        object.__setattr__(self, "confidence", float(self.confidence))
