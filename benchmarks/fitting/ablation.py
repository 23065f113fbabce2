"""The step-by-step ablation of the fitting changes for real frames (issue 14).

Each step is a switch of the existing configuration (:class:`perceive.fitting.config.FitConfig`
fields, and the pipeline's sanity filter), not a separate code path. Two kinds of rows:

- the *ladder*: every switch off (the fitting before issue 14), then the switches that are on in the
  default turned on one at a time, in the order of :data:`SWITCHES`, so the last row is the default;
- the *toggles*: the default with one switch flipped (off when the default has it on, on when not),
  which shows what each step does in the presence of all the others.

``permo eval pose --ablation KITTI_DIR`` runs them on KITTI object frames (detector and dense head
once per frame, then every variant's fit, KITTI AP and per-object diagnostics);
``permo eval fit --data VAL --ablation`` on a synthetic validation folder (A3DP, heading).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.errors import InputError
from core.log import get_logger, progress
from core.types import GroundPlane
from perceive.fitting.config import FitConfig

log = get_logger(__name__)

SIZE_PRIOR = "size_source"
"""The FitConfig field of the size-prior switch: its 'on' value depends on the data (real or synthetic)."""
SANITY = "sanity"
"""The one setting that is the pipeline's, not the fit's (PerceiveConfig.sanity)."""


@dataclass(frozen=True)
class Switch:
    """One step of issue 14 as settings of the existing configuration."""

    key: str
    """Short name ('tight_boxes', 'box_term', ...)."""
    label: str
    """What the step is, for the table."""
    off: dict
    """Settings with the step off (FitConfig fields, or ``sanity``)."""
    on: dict
    """Settings with the step on; ``size_source`` None here is filled in by the data's prior."""


_D = FitConfig()
SWITCHES: tuple[Switch, ...] = (
    Switch("sanity", "sanity filter", {SANITY: False}, {SANITY: True}),
    Switch("tight_boxes", "tight boxes", {"tight_boxes": False}, {"tight_boxes": True}),
    Switch("size_prior", "metric size prior", {SIZE_PRIOR: None}, {SIZE_PRIOR: None}),
    # The ground contact's std growing with distance (the plane's tilt error) is part of item 3.
    Switch("ground_contact", "ground contact by distance", {"ground_pitch_sigma_rad": 0.0},
           {"ground_pitch_sigma_rad": _D.ground_pitch_sigma_rad}),
    Switch("box_term", "2D-box term", {"lambda_box": 0.0}, {"lambda_box": _D.lambda_box}),
    Switch("yaw_hypotheses", "yaw hypotheses", {"yaw_hypotheses": False}, {"yaw_hypotheses": _D.yaw_hypotheses}),
    Switch("score", "fit-quality score", {"score_mode": "legacy"}, {"score_mode": _D.score_mode}),
)


@dataclass(frozen=True)
class Variant:
    """One row of the ablation."""

    name: str
    """Row label."""
    kind: str
    """'ladder' or 'toggle'."""
    settings: dict
    """The settings of every switch of the ablation (FitConfig fields, and ``sanity`` where it applies)."""

    def fit_config(self, base: FitConfig) -> FitConfig:
        return dataclasses.replace(base, **{k: v for k, v in self.settings.items() if k != SANITY})

    @property
    def sanity(self) -> bool:
        return bool(self.settings.get(SANITY, True))


def variants(size_source: str | None, switches: Sequence[str] | None = None,
             default_off: Sequence[str] = ()) -> list[Variant]:
    """The ladder and the toggles.

    ``size_source``: the metric size prior of the data ('kitti' for real frames, 'model' for the
    synthetic library) used when that step is on. ``switches``: the keys that apply (default all; the
    synthetic evaluation has no sanity filter). ``default_off``: steps the default leaves off (the size
    prior on synthetic data); they are not climbed in the ladder and are toggled on instead."""
    keys = list(switches) if switches is not None else [s.key for s in SWITCHES]
    unknown = set(keys) - {s.key for s in SWITCHES}
    if unknown:
        raise ValueError(f"unknown ablation switches {sorted(unknown)}")
    sw = [s for s in SWITCHES if s.key in keys]

    def on(s: Switch) -> dict:
        return {k: (size_source if k == SIZE_PRIOR else v) for k, v in s.on.items()}

    state = {s.key: False for s in sw}
    rows = []

    def settings() -> dict:
        out: dict = {}
        for s in sw:
            out.update(on(s) if state[s.key] else s.off)
        return out

    rows.append(Variant("baseline: all steps off (before issue 14)", "ladder", settings()))
    climbed = [s for s in sw if s.key not in default_off]
    for i, s in enumerate(climbed):
        state[s.key] = True
        last = " = default" if i == len(climbed) - 1 else ""
        rows.append(Variant(f"+ {s.label}{last}", "ladder", settings()))
    default = dict(state)
    for s in sw:
        state = dict(default)
        state[s.key] = not default[s.key]
        rows.append(Variant(f"default {'without' if default[s.key] else 'with'} {s.label}", "toggle", settings()))
    return rows


# --- KITTI object frames ------------------------------------------------------------------------

@dataclass(frozen=True)
class KittiFrame:
    """One KITTI object frame with what every variant's fit needs."""

    name: str
    """File stem ('000008')."""
    frame: object
    """The core.types.Frame (image and intrinsics)."""
    plane: tuple
    """Ground plane (n, d) of the KITTI rig in the camera frame (as ``permo perceive`` uses with a KITTI calib)."""
    offset: np.ndarray
    """(3,) camera 2 from the rectified camera 0 frame, metres (KITTI labels live in the latter)."""
    gt: list
    """Ground-truth KittiObjects of the frame."""
    dense: list
    """Dense results of the frame's detections (detector and dense head run once for all variants)."""


def check_kitti_root(root: Path, planes: bool = False) -> tuple[Path, list[str]]:
    """The KITTI object folder (with image_2, calib and label_2, and planes with ``planes``) and its
    frame stems; InputError otherwise."""
    root = Path(root)
    if (root / "training").is_dir() and not (root / "image_2").is_dir():
        root = root / "training"
    for sub in ("image_2", "calib", "label_2"):
        if not (root / sub).is_dir():
            raise InputError(f"--ablation {root}: no {sub}/ folder (a KITTI object split: image_2, calib, label_2)")
    names = sorted(p.stem for p in (root / "label_2").glob("*.txt"))
    if not names:
        raise InputError(f"--ablation {root}: no label_2/*.txt files")
    for n in names:
        for sub, suf in (("image_2", ".png"), ("calib", ".txt")) + ((("planes", ".txt"),) if planes else ()):
            if not (root / sub / f"{n}{suf}").is_file():
                raise InputError(f"--ablation {root}: label {n}.txt has no {sub}/{n}{suf}")
    return root, names


def read_kitti_plane(path: Path, offset: np.ndarray) -> GroundPlane:
    """The road plane of a KITTI ``planes/*.txt`` file (a x + b y + c z + d = 0 in the rectified
    camera-0 frame, fitted to the LiDAR road points; the normal points up, -y) as (n, d) in the
    camera-2 frame of :func:`perceive.fitting.ground.ground_plane`."""
    try:
        v = np.array([float(x) for x in path.read_text().split()[-4:]])
    except (OSError, ValueError):
        raise InputError(f"cannot read the plane a b c d of {path}") from None
    if len(v) != 4 or not np.all(np.isfinite(v)) or np.linalg.norm(v[:3]) < 1e-6:
        raise InputError(f"{path}: expected a plane a b c d on its last line")
    k = np.linalg.norm(v[:3])
    n, d = v[:3] / k, v[3] / k
    if n[1] > 0:  # the normal must point up (camera -y)
        n, d = -n, -d
    # A camera-2 point X2 is X_rect + offset: n . (X2 - offset) + d = 0.
    return GroundPlane(n, float(d - n @ np.asarray(offset, np.float64)))


def load_kitti_frames(root: Path, names: Sequence[str], perceiver, ground: str = "rig") -> list[KittiFrame]:
    """Read, detect and run the dense head on every frame once. ``ground``: 'rig' (the KITTI rig's
    camera 1.65 m over a level road, as ``permo perceive`` assumes with a KITTI calib) or 'planes'
    (each frame's LiDAR road plane: the ground a perfect estimate would give; a diagnostic)."""
    from core.camera import load_kitti_calib
    from core.frames import _read_image_rgb, iter_frames, resolve_intrinsics
    from core.road import ground_plane
    from perceive.folder import KITTI_CAMERA_HEIGHT_M
    from perceive.formats.kitti import read_label_file

    out = []
    for n in progress(names, desc="detect + dense", unit="frame"):
        img, calib = root / "image_2" / f"{n}.png", root / "calib" / f"{n}.txt"
        rgb = _read_image_rgb(img)
        if rgb is None:
            raise InputError(f"image {img} cannot be decoded")
        cam, _ = resolve_intrinsics(rgb.shape[1], rgb.shape[0], str(calib), None)
        frame = next(iter(iter_frames([(0, 0.0, rgb)], cam)))
        dense, _ = perceiver.detect_dense(frame, frame_id=n)
        offset = load_kitti_calib(calib).t_cam2_from_rect
        plane = (read_kitti_plane(root / "planes" / f"{n}.txt", offset) if ground == "planes"
                 else ground_plane(KITTI_CAMERA_HEIGHT_M))
        out.append(KittiFrame(n, frame, plane, offset, read_label_file(root / "label_2" / f"{n}.txt"), list(dense)))
    return out


def kitti_metrics(names: Sequence[str], gts: Sequence[list], dets: Sequence[list], sampling: str) -> dict:
    """The ablation's KITTI columns: Car R40 moderate AP3D / BEV / AOS / AP2D at IoU 0.5 and 0.7, the
    per-object medians (moderate) and the 2D recall at IoU 0.5 (moderate and all cars)."""
    from benchmarks.metrics.kitti3d import kitti_eval, per_object_diagnostics, summarize_diagnostics

    res = kitti_eval(gts, dets, classes=("Car",), sampling=sampling)
    row: dict = {}
    for iou in (0.5, 0.7):
        e = res.get("Car", iou, "moderate")
        row.update({f"ap3d_{iou}": e.ap3d_r40, f"bev_{iou}": e.bev_r40, f"aos_{iou}": e.aos_r40,
                    f"ap2d_{iou}": e.ap2d_r40})
    summ = summarize_diagnostics(per_object_diagnostics(names, gts, dets, "Car", 0.5))
    m = summ["moderate"]
    row.update({"median_yaw_error_deg": m["median_yaw_error_deg"], "median_depth_error_pct": m["median_depth_error_pct"],
                "median_height_error_pct": m["median_height_error_pct"], "recall_2d_moderate": m["recall_2d"],
                "recall_2d_all": summ["all"]["recall_2d"], "matched_all": summ["all"]["matched"],
                "n_gt_all": summ["all"]["n_gt"], "detections": sum(len(d) for d in dets)})
    return row


def run_kitti(frames: Sequence[KittiFrame], perceiver, rows: Sequence[Variant], sampling: str,
              on_row: Callable[[dict], None] | None = None) -> list[dict]:
    """Fit every frame under every variant (the perceiver's configuration is restored afterwards)."""
    from perceive.folder import kitti_line
    from perceive.formats.kitti import parse_line

    base_cfg, base_fit = perceiver.cfg, perceiver.fitter.cfg
    names, gts = [f.name for f in frames], [f.gt for f in frames]
    out = []
    try:
        for v in rows:
            perceiver.cfg = dataclasses.replace(base_cfg, sanity=v.sanity)
            perceiver.fitter.cfg = v.fit_config(base_fit)
            dets, cpu = [], 0.0
            for f in frames:
                t0 = time.process_time()
                res = perceiver.fit_dense(f.frame, list(f.dense), ground=f.plane, texture=False)
                cpu += time.process_time() - t0
                fy = f.frame.camera.fy
                dets.append([parse_line(kitti_line(tv.fit, f.offset, fy)) for tv in res.perception.vehicles])
            row = {"step": v.name, "kind": v.kind, "settings": v.settings, **kitti_metrics(names, gts, dets, sampling),
                   "fit_cpu_s_per_frame": cpu / max(len(frames), 1)}
            out.append(row)
            if on_row is not None:
                on_row(row)
    finally:
        perceiver.cfg, perceiver.fitter.cfg = base_cfg, base_fit
    return out


KITTI_COLUMNS = (("AP3D@0.5", "ap3d_0.5", 1), ("AP3D@0.7", "ap3d_0.7", 1), ("BEV@0.5", "bev_0.5", 1),
                 ("AOS@0.5", "aos_0.5", 1), ("AOS@0.7", "aos_0.7", 1), ("yaw deg", "median_yaw_error_deg", 1),
                 ("depth %", "median_depth_error_pct", 1), ("height %", "median_height_error_pct", 1),
                 ("2D recall mod / all", ("recall_2d_moderate", "recall_2d_all"), 2),
                 ("fit CPU s/frame", "fit_cpu_s_per_frame", 3))
SYNTH_COLUMNS = (("A3DP-Abs", ("a3dp_abs", "mean"), 1), ("c-l / c-s", (("a3dp_abs", "c_l"), ("a3dp_abs", "c_s")), 1),
                 ("A3DP-Rel", ("a3dp_rel", "mean"), 1), ("W/H/L %", "whl_error_pct", 1),
                 ("rotation deg", "rotation_error_deg_median", 1), ("translation m", "translation_error_m_median", 2),
                 ("heading right / flipped %", ("heading_right_pct", "heading_flipped_pct"), 1),
                 ("ms/vehicle", "ms_per_vehicle_median", 1))


def _value(row: dict, key):
    if isinstance(key, str):
        return row.get(key)
    if len(key) == 2 and all(isinstance(k, str) for k in key) and isinstance(row.get(key[0]), dict):
        return row[key[0]].get(key[1])
    return [_value(row, k) for k in key]


def _fmt(v, nd: int) -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "n/a"
    if isinstance(v, (list, tuple)):
        return " / ".join(_fmt(x, nd) for x in v)
    return f"{float(v):.{nd}f}"


def markdown_table(rows: Sequence[dict], columns) -> str:
    """The ablation as a Markdown table (one row per variant)."""
    head = "| step | " + " | ".join(c[0] for c in columns) + " |"
    lines = [head, "|" + "---|" * (len(columns) + 1)]
    for r in rows:
        cells = [_fmt(_value(r, key), nd) for _, key, nd in columns]
        name = f"**{r['step']}**" if r["step"].endswith("= default") else r["step"]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
