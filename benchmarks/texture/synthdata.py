"""Ground truth for texture evaluation from a ``permo-synth/1`` folder (``permo synth images`` or
``permo synth video``): image, camera, ground-truth fits (pose + PCA shape), instance map and each
vehicle's true texture atlas (``synth.appearance.recolour_atlas`` of the labelled appearance)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from core.errors import InputError
from core.types import CameraIntrinsics, VehicleFit
from synth import appearance as appm


@dataclass
class GTVehicle:
    instance_id: int
    fit: VehicleFit
    appearance: appm.VehicleAppearance
    visible_px: int
    track_id: int | None


@dataclass
class GTSample:
    index: int
    image: np.ndarray
    camera: CameraIntrinsics
    instance: np.ndarray
    """(H, W) int32 instance ids (0 background)."""
    vehicles: list[GTVehicle]
    """PCA-shaped vehicles (CAD-shaped ones, which have no shape coefficients, are left out)."""
    all_instance_ids: list[int]


def appearance_from_json(d: dict) -> appm.VehicleAppearance:
    return appm.VehicleAppearance(
        paint=tuple(d["paint_linear_rgb"]), metallic=float(d["metallic"]), gloss=float(d["gloss"]),
        glass_tint=tuple(d["glass_tint_linear_rgb"]), headlights_on=bool(d["headlights_on"]),
        brake_lights_on=bool(d["brake_lights_on"]), tyre_shade=float(d["tyre_shade"]),
        rim=tuple(d["rim_linear_rgb"]), dirt=float(d["dirt"]))


def gt_atlas(template, app: appm.VehicleAppearance) -> np.ndarray:
    """(H, W, 3) uint8 true albedo atlas of a vehicle (what the renderer shades)."""
    return appm.recolour_atlas(template.prior_atlas, template.atlas_part, app)


def sample_indices(data: Path) -> list[int]:
    lab = data / "labels"
    if not lab.is_dir():
        raise InputError(f"{data} is not a permo-synth folder (no labels/); make one with `permo synth images`")
    return sorted(int(p.stem) for p in lab.glob("*.json") if p.stem.isdigit())


def load_sample(data: Path, index: int, model) -> GTSample:
    st = f"{index:06d}"
    doc = json.loads((data / "labels" / f"{st}.json").read_text())
    c = doc["camera"]
    cam = CameraIntrinsics(fx=c["fx"], fy=c["fy"], cx=c["cx"], cy=c["cy"], width=c["width"], height=c["height"])
    bgr = cv2.imread(str(data / "image_2" / f"{st}.png"), cv2.IMREAD_COLOR)
    if bgr is None:
        raise InputError(f"cannot read {data / 'image_2' / (st + '.png')}")
    image = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    inst = cv2.imread(str(data / "instance" / f"{st}.png"), cv2.IMREAD_UNCHANGED).astype(np.int32)
    track_ids = doc.get("track_ids")
    vehicles = []
    all_ids = []
    for k, v in enumerate(doc["vehicles"]):
        all_ids.append(int(v["instance_id"]))
        if v.get("shape_coeffs") is None:
            continue
        s = np.asarray(v["shape_coeffs"], np.float32)
        mesh = model.mesh(s)
        fit = VehicleFit(T_cam_from_vehicle=np.asarray(v["T_cam_from_vehicle"], np.float64), shape_coeffs=s,
                         dimensions_lwh=model.dimensions(mesh.vertices), vehicle_type=v["type"], mesh=mesh,
                         confidence=1.0)
        vehicles.append(GTVehicle(int(v["instance_id"]), fit, appearance_from_json(v["appearance"]),
                                  int(v["visible_px"]), None if track_ids is None else int(track_ids[k])))
    return GTSample(index, image, cam, inst, vehicles, all_ids)
