"""Camera intrinsics from files, undistortion, projection and back-projection.

Sources of intrinsics, in the order ``resolve_intrinsics`` tries them:

* a KITTI calib file (``P2: ...`` line, 3x4): K = P2[:, :3]; the image size comes from the images;
* a JSON or YAML file: ``K`` (3x3) or ``fx, fy, cx, cy``; optional ``dist`` (also accepted:
  ``dist_k1k2p1p2k3``, ``distortion``); image size as ``width``/``height`` or ``image_size_wh``;
* ``--fov``: horizontal field of view in degrees, principal point at the image centre;
* nothing: a 60 degree horizontal field of view is assumed (and the caller says so).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from core.errors import InputError
from core.types import CameraIntrinsics

DEFAULT_HFOV_DEG = 60.0
"""Assumed horizontal field of view when no intrinsics are given (typical dashcams: 50-70 degrees)."""

FOV_RANGE_DEG = (1.0, 179.0)
"""Fields of view (horizontal and vertical) a real camera can have; focal lengths outside them are typos."""
MAX_ASPECT = 4.0
"""Largest fx/fy (or fy/fx): pixels of real sensors are close to square."""
MAX_DIST_COEFF = 1000.0
"""Largest |distortion coefficient|: real lenses stay far below (rational-model terms reach tens)."""
MAX_NESTING = 64
"""Deepest nesting of lists/objects read from an intrinsics file (the parsers recurse)."""
MAX_CALIB_BYTES = 16 << 20
"""Largest calibration or intrinsics file read (a KITTI calib file is about 1 KB; a deeply indented
YAML file is refused for its nesting first)."""
MAX_BASELINE_M = 10.0
"""Largest camera offset P2 may encode (KITTI's camera 2 is 6 cm from the reference camera)."""
RIGID_TOL = 1e-3
"""How far R0_rect may be from a rotation (KITTI prints 6 digits)."""


def checked_intrinsics(fx: float, fy: float, cx: float, cy: float, width: int, height: int,
                       dist: tuple[float, ...] | None, source: str) -> CameraIntrinsics:
    """CameraIntrinsics after checking every value is finite and physically plausible; InputError
    naming ``source`` and the value otherwise (checked here so every file format gets the same rules)."""
    for name, v in (("fx", fx), ("fy", fy), ("cx", cx), ("cy", cy)):
        if not math.isfinite(v):
            raise InputError(f"{source}: {name} must be a finite number, got {v}")
    if width <= 0 or height <= 0:
        raise InputError(f"{source}: image size must be positive, got {width}x{height}")
    if fx <= 0 or fy <= 0:
        raise InputError(f"{source}: focal lengths must be positive, got fx={fx:g}, fy={fy:g}")
    lo, hi = FOV_RANGE_DEG
    for name, f, n in (("horizontal", fx, width), ("vertical", fy, height)):
        fov = math.degrees(2.0 * math.atan(n / (2.0 * f)))
        if not lo <= fov <= hi:
            raise InputError(f"{source}: {'fx' if name == 'horizontal' else 'fy'}={f:g} gives a {name} field "
                             f"of view of {fov:.3g} degrees for {n}-pixel images; expected {lo:g}-{hi:g}")
    if not 1.0 / MAX_ASPECT <= fx / fy <= MAX_ASPECT:
        raise InputError(f"{source}: fx/fy = {fx / fy:.3g}; pixels that far from square are not a real camera")
    if not (-width <= cx <= 2 * width and -height <= cy <= 2 * height):
        raise InputError(f"{source}: principal point ({cx:g}, {cy:g}) is far outside the {width}x{height} image")
    if dist is not None:
        if not all(math.isfinite(d) for d in dist):
            raise InputError(f"{source}: distortion coefficients must be finite numbers")
        if max(abs(d) for d in dist) > MAX_DIST_COEFF:
            raise InputError(f"{source}: distortion coefficient {max(dist, key=abs):g} is implausibly large "
                             f"(|k| <= {MAX_DIST_COEFF:g})")
    return CameraIntrinsics(fx=fx, fy=fy, cx=cx, cy=cy, width=width, height=height, dist=dist)


def check_K(K: np.ndarray, source: str) -> np.ndarray:
    """A pinhole camera matrix: finite, upper triangular with K[2,2] = 1 and no skew (the product's
    projection has none: a skewed K would be silently squared)."""
    K = np.asarray(K, dtype=np.float64)
    if not np.all(np.isfinite(K)):
        raise InputError(f"{source}: K has non-finite values (nan or inf)")
    scale = max(abs(K[0, 0]), abs(K[1, 1]), 1.0)
    if abs(K[2, 2] - 1.0) > 1e-6:
        raise InputError(f"{source}: K[2,2] must be 1, got {K[2, 2]:g}")
    if max(abs(K[1, 0]), abs(K[2, 0]), abs(K[2, 1])) > 1e-9 * scale:
        raise InputError(f"{source}: K must be upper triangular (K[1,0], K[2,0], K[2,1] = 0), got "
                         f"{K[1, 0]:g}, {K[2, 0]:g}, {K[2, 1]:g}")
    if abs(K[0, 1]) > 1e-6 * scale:
        raise InputError(f"{source}: K has skew {K[0, 1]:g} (K[0,1]); only cameras without skew are supported")
    return K


def _depth(data, limit: int = MAX_NESTING) -> int:
    """Nesting depth of parsed JSON/YAML, stopping at ``limit`` (iterative: no recursion to exhaust)."""
    stack = [(data, 1)]
    deepest = 0
    while stack:
        node, d = stack.pop()
        deepest = max(deepest, d)
        if deepest > limit:
            return deepest
        children = node.values() if isinstance(node, dict) else node if isinstance(node, list) else ()
        stack.extend((c, d + 1) for c in children if isinstance(c, (dict, list)))
    return deepest


@dataclass(frozen=True)
class KittiCalib:
    """The parts of a KITTI object calib file the product uses."""

    P2: np.ndarray
    """(3, 4) float64 projection rectified reference camera (cam 0) -> image 2, pixels."""
    R0_rect: np.ndarray
    """(3, 3) float64 rectifying rotation (identity if the file has none)."""

    @property
    def K(self) -> np.ndarray:
        """(3, 3) intrinsics of camera 2."""
        return self.P2[:, :3].copy()

    @property
    def t_cam2_from_rect(self) -> np.ndarray:
        """(3,) metres: camera-2 frame = rectified frame + this offset (P2 = K [I | t]).

        KITTI labels live in the rectified cam-0 frame; adding this offset moves them into the
        camera-2 frame the images were taken in (about 6 cm along x).
        """
        return np.linalg.solve(self.K, self.P2[:, 3])

    def intrinsics(self, width: int, height: int, source: str = "KITTI calib") -> CameraIntrinsics:
        """Camera 2's intrinsics for images of (width, height); InputError when they are implausible."""
        K = self.K
        return checked_intrinsics(K[0, 0], K[1, 1], K[0, 2], K[1, 2], width, height, None, source)


def _read_text(path: Path, what: str) -> str:
    from core.validate import read_bounded_text

    return read_bounded_text(path, what, limit=MAX_CALIB_BYTES)


def _parse_row(values: list[str], n: int, key: str, path: Path) -> np.ndarray:
    try:
        arr = np.array([float(v) for v in values], dtype=np.float64)
    except ValueError:
        raise InputError(f"KITTI calib {path}: {key} has non-numeric values") from None
    if arr.size != n:
        raise InputError(f"KITTI calib {path}: {key} has {arr.size} values, expected {n}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"KITTI calib {path}: {key} has non-finite values (nan or inf)")
    return arr


def _calib_rows(text: str, path: Path) -> dict[str, list[str]]:
    rows: dict[str, list[str]] = {}
    for line in text.splitlines():
        if ":" not in line:
            continue
        key, _, rest = line.partition(":")
        key = key.strip()
        if key in rows and rows[key] != rest.split():
            raise InputError(f"KITTI calib {path} has two different {key} lines; keep one")
        rows[key] = rest.split()
    return rows


def load_kitti_calib(path: str | Path, text: str | None = None) -> KittiCalib:
    """Parse a KITTI object calib file (``P0..P3``, ``R0_rect``, ``Tr_velo_to_cam`` lines), already read
    as ``text`` where given (a pipe can be read only once). Every value the product uses is checked:
    P2 = K [I | t] with a pinhole K, a plausible offset t, and R0_rect a rotation."""
    path = Path(path)
    rows = _calib_rows(_read_text(path, "calib file") if text is None else text, path)
    if "P2" not in rows:
        raise InputError(f"calib file {path} has no P2 line; expected a KITTI object calib file")
    P2 = _parse_row(rows["P2"], 12, "P2", path).reshape(3, 4)
    if abs(np.linalg.det(P2[:, :3])) < 1e-9:
        raise InputError(f"calib file {path}: P2 is singular")
    check_K(P2[:, :3], f"KITTI calib {path}: P2")
    t = np.linalg.solve(P2[:, :3], P2[:, 3])
    if np.linalg.norm(t) > MAX_BASELINE_M:
        raise InputError(f"KITTI calib {path}: P2 puts camera 2 {np.linalg.norm(t):.3g} m from the reference "
                         f"camera; at most {MAX_BASELINE_M:g} m is plausible")
    R0 = _parse_row(rows["R0_rect"], 9, "R0_rect", path).reshape(3, 3) if "R0_rect" in rows else np.eye(3)
    if np.abs(R0 @ R0.T - np.eye(3)).max() > RIGID_TOL or np.linalg.det(R0) < 0:
        raise InputError(f"KITTI calib {path}: R0_rect is not a rotation matrix")
    return KittiCalib(P2=P2, R0_rect=R0)


def _num(d: dict, key: str, path: Path) -> float:
    v = d[key]
    if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
        raise InputError(f"intrinsics file {path}: {key} must be a finite number, got {v!r}")
    return float(v)


def load_intrinsics_file(path: str | Path, image_size: tuple[int, int] | None = None) -> CameraIntrinsics:
    """Intrinsics from a KITTI calib, JSON or YAML file. ``image_size`` = (width, height) fills in
    a size the file lacks (KITTI calib files never have one)."""
    path = Path(path)
    text = _read_text(path, "intrinsics file")
    if path.suffix.lower() == ".txt" or text.lstrip().startswith("P0:") or "\nP2:" in text:
        calib = load_kitti_calib(path, text)
        if image_size is None:
            raise InputError(f"calib file {path} has no image size; it is taken from the images")
        return calib.intrinsics(*image_size, source=f"calib file {path}")
    from core.validate import load_json_text, load_yaml_text

    where = f"intrinsics file {path}"
    if path.suffix.lower() in (".yaml", ".yml"):
        data = load_yaml_text(text, where)
    else:
        data = load_json_text(text, where, max_depth=MAX_NESTING)
    if _depth(data) > MAX_NESTING:
        raise InputError(f"intrinsics file {path} is nested more than {MAX_NESTING} levels deep")
    if not isinstance(data, dict):
        raise InputError(f"intrinsics file {path} must hold an object with K or fx/fy/cx/cy")
    if "K" in data:
        try:
            K = np.asarray(data["K"], dtype=np.float64).reshape(3, 3)
        except (ValueError, TypeError):
            raise InputError(f"intrinsics file {path}: K must be a 3x3 matrix of numbers") from None
        check_K(K, f"intrinsics file {path}")
        fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    elif all(k in data for k in ("fx", "fy", "cx", "cy")):
        fx, fy, cx, cy = (_num(data, k, path) for k in ("fx", "fy", "cx", "cy"))
    else:
        raise InputError(f"intrinsics file {path} needs K (3x3) or fx, fy, cx, cy")
    dist = None
    for key in ("dist", "dist_k1k2p1p2k3", "distortion", "D"):
        if key in data and data[key] is not None:
            try:
                dist = tuple(float(v) for v in np.asarray(data[key], dtype=np.float64).ravel())
            except (ValueError, TypeError):
                raise InputError(f"intrinsics file {path}: {key} must be a list of numbers") from None
            if len(dist) not in (4, 5, 8, 12, 14):
                raise InputError(f"intrinsics file {path}: {key} has {len(dist)} values, expected 4, 5, 8, 12 or 14")
            break
    size = None
    if "image_size_wh" in data:
        size = data["image_size_wh"]
    elif "width" in data and "height" in data:
        size = (data["width"], data["height"])
    if size is not None:
        try:
            w, h = (int(v) for v in size)
        except (ValueError, TypeError, OverflowError):
            raise InputError(f"intrinsics file {path}: image size must be two integers") from None
    elif image_size is not None:
        w, h = image_size
    else:
        raise InputError(f"intrinsics file {path} has no image size (width/height)")
    return checked_intrinsics(float(fx), float(fy), float(cx), float(cy), w, h, dist, f"intrinsics file {path}")


def intrinsics_from_fov(width: int, height: int, hfov_deg: float) -> CameraIntrinsics:
    """Square pixels, principal point at the image centre, the given horizontal field of view."""
    if not 1.0 <= hfov_deg <= 179.0:
        raise InputError(f"--fov must be between 1 and 179 degrees, got {hfov_deg}")
    f = width / (2.0 * math.tan(math.radians(hfov_deg) / 2.0))
    return CameraIntrinsics(fx=f, fy=f, cx=(width - 1) / 2.0, cy=(height - 1) / 2.0, width=width, height=height)


def scaled(cam: CameraIntrinsics, width: int, height: int) -> CameraIntrinsics:
    """The same camera for an image resized to (width, height)."""
    sx, sy = width / cam.width, height / cam.height
    return replace(cam, fx=cam.fx * sx, fy=cam.fy * sy, cx=(cam.cx + 0.5) * sx - 0.5,
                   cy=(cam.cy + 0.5) * sy - 0.5, width=width, height=height)


class Undistorter:
    """Removes lens distortion with a precomputed remap; the output keeps K (alpha = 0 crop free).

    Thin state around ``cv2.initUndistortRectifyMap`` so a video pays for the map once.
    """

    def __init__(self, cam: CameraIntrinsics):
        import cv2

        if cam.dist is None:
            raise ValueError("camera has no distortion to remove")
        self.source = cam
        self.target = replace(cam, dist=None)
        self._maps = cv2.initUndistortRectifyMap(cam.K, np.asarray(cam.dist), None, cam.K,
                                                 (cam.width, cam.height), cv2.CV_16SC2)

    def __call__(self, image: np.ndarray) -> np.ndarray:
        import cv2

        return cv2.remap(image, self._maps[0], self._maps[1], interpolation=cv2.INTER_LINEAR)


def project(cam: CameraIntrinsics, points_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project (N, 3) camera-frame points (undistorted pinhole).

    Returns (N, 2) float64 pixel coordinates and (N,) depths z; points with z <= 0 get NaN pixels.
    """
    p = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
    z = p[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = cam.fx * p[:, 0] / z + cam.cx
        v = cam.fy * p[:, 1] / z + cam.cy
    uv = np.stack([u, v], axis=1)
    uv[z <= 0] = np.nan
    return uv, z


def crop_camera(cam: CameraIntrinsics, window: tuple[int, int, int, int]) -> CameraIntrinsics:
    """The camera of the pixel window ``(row0, row1, col0, col1)`` (half-open) of ``cam``'s image:
    the principal point shifted, the size the window's; a pixel (r, c) of the crop is (r + row0,
    c + col0) of the frame."""
    r0, r1, c0, c1 = (int(x) for x in window)
    if not (0 <= r0 < r1 <= cam.height and 0 <= c0 < c1 <= cam.width):
        raise ValueError(f"window {window} is not inside the {cam.width}x{cam.height} image")
    return replace(cam, cx=cam.cx - c0, cy=cam.cy - r0, width=c1 - c0, height=r1 - r0)


def back_project(cam: CameraIntrinsics, uv: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """(N, 2) pixels with (N,) depths z -> (N, 3) camera-frame points. Inverse of :func:`project`."""
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    z = np.asarray(depth, dtype=np.float64).reshape(-1)
    x = (uv[:, 0] - cam.cx) / cam.fx * z
    y = (uv[:, 1] - cam.cy) / cam.fy * z
    return np.stack([x, y, z], axis=1)


def pixel_rays(cam: CameraIntrinsics, uv: np.ndarray) -> np.ndarray:
    """(N, 2) pixels -> (N, 3) unit ray directions in the camera frame."""
    d = back_project(cam, uv, np.ones(len(np.asarray(uv).reshape(-1, 2))))
    return d / np.linalg.norm(d, axis=1, keepdims=True)
