"""``permo eval ego``: camera ego-motion against the ground-truth poses of a ``permo synth video`` clip."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from core.errors import InputError


@dataclass(frozen=True)
class EvalEgoJob:
    """``permo eval ego``: the clip whose camera poses are known."""

    clip: str
    """A ``permo synth video --ego-motion`` folder."""
    bundle: str | None = None
    """'on' / 'off': the sliding-window bundle adjustment over the odometry; None: EgoMotionConfig's default."""


def run(job: EvalEgoJob) -> dict:
    from core.geometry import invert_T
    from core.types import CameraIntrinsics
    from tracking.config import EgoMotionConfig
    from tracking.ego_motion import EgoMotion

    clip = Path(job.clip)
    try:
        meta = json.loads((clip / "manifest.json").read_text())["camera"]
        P = np.loadtxt(clip / "poses.txt").reshape(-1, 3, 4)
    except (OSError, KeyError, ValueError) as e:
        raise InputError(f"{clip} is not a synthetic clip with poses.txt ({e})") from None
    cam = CameraIntrinsics(fx=meta["fx"], fy=meta["fy"], cx=meta["cx"], cy=meta["cy"], width=meta["width"],
                           height=meta["height"])
    gt = np.tile(np.eye(4), (len(P), 1, 1))
    gt[:, :3] = P
    cfg = EgoMotionConfig() if job.bundle is None else EgoMotionConfig(bundle=job.bundle == "on")
    ego = EgoMotion(cam, meta["height_m"], np.radians(meta.get("pitch_deg", 0.0)), cfg)
    frames = sorted((clip / "image_2").glob("*.png"))[: len(gt)]
    fps = float(json.loads((clip / "manifest.json").read_text()).get("fps", 10.0))
    est = []
    for k, f in enumerate(frames):
        img = cv2.cvtColor(cv2.imread(str(f)), cv2.COLOR_BGR2RGB)
        inst = cv2.imread(str(clip / "instance" / f.name), cv2.IMREAD_UNCHANGED)
        est.append(ego.update(img, inst > 0, time_s=k / fps))
    est = np.stack(est)
    # Compare camera positions relative to the first frame (both trajectories start there).
    g = np.stack([invert_T(gt[0]) @ T for T in gt[: len(est)]])[:, :3, 3]
    e = np.stack([invert_T(est[0]) @ T for T in est])[:, :3, 3]
    err = np.linalg.norm(g - e, axis=1)
    travelled = float(np.sum(np.linalg.norm(np.diff(g, axis=0), axis=1)))
    out = {"clip": str(clip), "bundle": cfg.bundle, "frames": len(est), "travelled_m": travelled, "final_error_m": float(err[-1]),
           "final_error_pct": 100.0 * float(err[-1]) / max(travelled, 1e-9), "rms_error_m": float(np.sqrt(np.mean(err ** 2)))}
    return out
