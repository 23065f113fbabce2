"""One labelled synthetic street image: sample a scene, render it, annotate every vehicle.

Everything is drawn from ``np.random.default_rng(SeedSequence([seed, index]))``, so a sample depends
only on (seed, index, config) -- not on worker count or the order samples are made in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from core.geometry import (
    R_WORLD_FROM_CAM_LEVEL,
    T_cam_from_vehicle_to_kitti,
    invert_T,
    make_T,
    quat_from_matrix,
    rot_x,
    rot_z,
    transform_points,
)
from core.types import CameraIntrinsics, VehicleMesh
from perceive.render.raster import get_rasterizer
from perceive.render.scene import LabelMaps, RenderVehicle, SceneGeometry
from synth import appearance as appm
from synth import background as bgm
from synth import layout as lay
from synth.render import SensorSetup, TemplateLook, sensor, shade

TYPE_PROBS = {"coupe": 0.07, "hatchback": 0.2, "notchback": 0.24, "suv": 0.22, "mpv": 0.1, "pickup": 0.06,
              "van": 0.11}
KITTI_CLASS = {"coupe": "Car", "hatchback": "Car", "notchback": "Car", "suv": "Car", "mpv": "Car",
               "pickup": "Car", "van": "Van"}
"""KITTI class per vehicle type (KITTI annotates minivans and pickups as Car, box vans as Van)."""

@dataclass(frozen=True)
class CameraRig:
    """Intrinsics plus how the camera sits on the ego vehicle."""

    name: str
    intrinsics: CameraIntrinsics
    height_m: float
    pitch_deg: float = 0.0
    """Downward pitch, degrees (mean; jittered per image)."""


def T_world_from_cam(x: float, y: float, h: float, yaw: float, pitch_down: float, roll: float) -> np.ndarray:
    R = rot_z(yaw) @ R_WORLD_FROM_CAM_LEVEL @ rot_x(-pitch_down) @ rot_z(roll)
    return make_T(R, [x, y, h])


@dataclass
class VehicleSpec:
    vehicle_type: str
    coeffs: np.ndarray | None
    mesh: VehicleMesh
    dims: np.ndarray
    appearance: appm.VehicleAppearance
    cad_source: str | None = None
    template: str = "car"
    """The template the mesh was sampled from (``core.types.VEHICLE_TEMPLATES``); ``coeffs`` are in its
    shape space."""


class ShapeSource:
    """Where vehicle shapes come from: the PCA model, optionally CAD meshes aligned to the template."""

    def __init__(self, model, cad_vertices: list[tuple[str, str, np.ndarray]] | None = None,
                 heavy_share: float = 0.0):
        if not 0.0 <= heavy_share <= 1.0:
            raise ValueError(f"heavy_share must be in [0, 1], got {heavy_share}")
        self.model = model
        self.cad = cad_vertices or []
        self.heavy_share = float(heavy_share)
        """Share of vehicles drawn from the heavy templates (box truck, tanker, bus) instead of cars."""
        t = model.template
        names = None
        if getattr(t, "face_material", None) is not None:
            from perceive.vehicle_model.template import MATERIAL_NAMES as names
        self.look = TemplateLook(t.prior_atlas, t.atlas_part, getattr(t, "face_material", None), names)

    def sample(self, rng: np.random.Generator, night: bool) -> VehicleSpec:
        app = appm.sample_appearance(rng, night)
        # No extra draw without heavy vehicles: the car-only datasets stay byte-identical.
        if self.heavy_share > 0 and rng.random() < self.heavy_share:
            return self._heavy(rng, app)
        if self.cad and rng.random() < 0.5:
            name, vtype, verts = self.cad[int(rng.integers(len(self.cad)))]
            m = self.model.template.mesh
            mesh = VehicleMesh(vertices=verts, faces=m.faces, face_part=m.face_part, uv=m.uv, uv_faces=m.uv_faces)
            return VehicleSpec(vtype, None, mesh, np.asarray(self.model.dimensions(verts), np.float64), app, name)
        types = list(TYPE_PROBS)
        vtype = types[int(rng.choice(len(types), p=np.array([TYPE_PROBS[k] for k in types])))]
        coeffs = np.asarray(self.model.sample_coeffs(vtype, rng), np.float32)
        mesh = self.model.mesh(coeffs)
        return VehicleSpec(vtype, coeffs, mesh, np.asarray(self.model.dimensions(mesh.vertices), np.float64), app)

    def _heavy(self, rng: np.random.Generator, app: appm.VehicleAppearance) -> VehicleSpec:
        """A box truck, tanker or bus from its template's shape space (body type ``van``, the nearest)."""
        from perceive.vehicle_model.heavy import HEAVY_KINDS, heavy_model

        kind = HEAVY_KINDS[int(rng.integers(len(HEAVY_KINDS)))]
        model = heavy_model(kind)
        coeffs = np.asarray(model.sample_coeffs("van", rng), np.float32)
        mesh = model.mesh(coeffs)
        return VehicleSpec("van", coeffs, mesh, np.asarray(model.dimensions(mesh.vertices), np.float64), app,
                           template=kind)


@dataclass
class VehicleLabel:
    """Everything known about one vehicle of a sample (written to the per-image JSON)."""

    instance_id: int
    spec: VehicleSpec
    T_cam_from_vehicle: np.ndarray
    T_world_from_vehicle: np.ndarray
    placement: lay.Placement
    visible_px: int
    full_px: float
    in_image_px: float
    box_visible: tuple[float, float, float, float] | None
    box_full: tuple[float, float, float, float]
    box_lo: np.ndarray
    box_hi: np.ndarray
    keypoints_3d: np.ndarray
    keypoints_2d: np.ndarray
    keypoints_visible: np.ndarray

    @property
    def truncation(self) -> float:
        return float(np.clip(1.0 - self.in_image_px / max(self.full_px, 1e-9), 0.0, 1.0))

    @property
    def occlusion(self) -> float:
        return float(np.clip(1.0 - self.visible_px / max(self.in_image_px, 1e-9), 0.0, 1.0))

    @property
    def kitti_occluded(self) -> int:
        o = self.occlusion
        return 0 if o <= 0.1 else (1 if o <= 0.5 else 2)


@dataclass
class Sample:
    index: int
    seed: int
    rig: CameraRig
    rgb: np.ndarray
    labels: LabelMaps
    vehicles: list[VehicleLabel]
    T_world_from_cam: np.ndarray
    road: lay.Road
    scenario: str
    env: bgm.Environment
    sensor_info: dict
    extra: dict = field(default_factory=dict)


def sample_rng(seed: int, index: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(index)]))


_CLOSED_CACHE: dict[int, tuple[np.ndarray, bool]] = {}


def is_closed(faces: np.ndarray) -> bool:
    """Every edge of the triangle mesh is shared by exactly two faces (cached per faces array)."""
    hit = _CLOSED_CACHE.get(id(faces))
    if hit is not None and hit[0] is faces:
        return hit[1]
    f = np.asarray(faces, np.int64)
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    closed = bool(len(f)) and bool((counts == 2).all())
    if len(_CLOSED_CACHE) > 16:
        _CLOSED_CACHE.clear()
    _CLOSED_CACHE[id(faces)] = (faces, closed)  # the array is kept so its id cannot be reused
    return closed


_ATLAS_SIZE = (2048, 1024)
"""Buffer the silhouettes of one image are packed into (scenes that overflow it take more draws)."""


def _full_silhouettes(meshes: list[tuple[np.ndarray, np.ndarray]], cam: CameraIntrinsics,
                      boxes: list[tuple[float, float, float, float]], tile: int = 256) -> list[tuple[float, float]]:
    """(total, inside-image) silhouette area in image pixels of each vehicle ``(vertices_cam, faces)``
    rendered alone (nothing occluding it, the image unbounded).

    A vehicle's full 2D box is rasterised on the image's own pixel grid (exact counts), or, when the
    box is larger than ``tile``, on a grid scaled down to fit it (areas scaled back up). All vehicles
    of an image are drawn together, each into its own cell of one buffer.
    """
    jobs, sizes = [], []
    for (vc, faces), (x1, y1, x2, y2) in zip(meshes, boxes):
        x0, y0 = math.floor(x1), math.floor(y1)
        s = min(1.0, tile / max(x2 - x0 + 2, y2 - y0 + 2))
        if s == 1.0:
            jobs.append((x0, y0, s, (vc, faces, cam.fx, cam.fy, cam.cx - x0, cam.cy - y0)))
        else:
            jobs.append((x0, y0, s, (vc, faces, cam.fx * s, cam.fy * s, (cam.cx - x0 + 0.5) * s - 0.5,
                                     (cam.cy - y0 + 0.5) * s - 0.5)))
        # Covered pixel centres lie in the projected box: columns 0 .. (x2 - x0) s of the cell.
        sizes.append((min(tile, math.floor((x2 - x0 + 0.5) * s) + 2), min(tile, math.floor((y2 - y0 + 0.5) * s) + 2)))
    # Closed meshes: half the triangles give the same silhouette (see IdRasterizer.rasterize_cells).
    closed = all(is_closed(f) for _, f in meshes)
    r = get_rasterizer(*_ATLAS_SIZE)
    cells: list = [None] * len(jobs)
    todo = list(range(len(jobs)))
    while todo:
        got = r.rasterize_cells([jobs[k][3] for k in todo], [sizes[k] for k in todo], cull=closed)
        for k, ids in zip(todo, got):
            cells[k] = ids
        todo = [k for k in todo if cells[k] is None]
    out = []
    for (x0, y0, s, _), ids in zip(jobs, cells):
        h, w = ids.shape
        if s == 1.0:
            c0, c1 = max(0, -x0), min(w, cam.width - x0)
            r0, r1 = max(0, -y0), min(h, cam.height - y0)
        else:  # cell pixel t lies at image coordinate (t + 0.5) / s - 0.5 + x0
            c0 = next((t for t in range(w) if (t + 0.5) / s - 0.5 + x0 >= -0.5), w)
            c1 = next((t for t in range(w) if (t + 0.5) / s - 0.5 + x0 >= cam.width - 0.5), w)
            r0 = next((t for t in range(h) if (t + 0.5) / s - 0.5 + y0 >= -0.5), h)
            r1 = next((t for t in range(h) if (t + 0.5) / s - 0.5 + y0 >= cam.height - 0.5), h)
        full = np.count_nonzero(ids)
        inside = np.count_nonzero(ids[r0:max(r0, r1), c0:max(c0, c1)])
        out.append((float(full) / s**2, float(inside) / s**2))
    return out


def pose_in_view(spec: VehicleSpec, p: lay.Placement, Tcw: np.ndarray, cam: CameraIntrinsics):
    """(T_world_from_vehicle, T_cam_from_vehicle) of a placed vehicle, or None when it is behind or too
    close to the camera plane (< 0.5 m) or projects entirely outside the image."""
    Tw = make_T(rot_z(p.yaw), [p.x, p.y, 0.0])
    Tc = Tcw @ Tw
    vc = transform_points(Tc, spec.mesh.vertices)
    if vc[:, 2].min() < 0.5:
        return None
    uvp = vc[:, :2] / vc[:, 2:3] * [cam.fx, cam.fy] + [cam.cx, cam.cy]
    if uvp[:, 0].max() < 0 or uvp[:, 0].min() > cam.width - 1 or uvp[:, 1].max() < 0 \
            or uvp[:, 1].min() > cam.height - 1:
        return None
    return Tw, Tc


def generate_sample(shapes: ShapeSource, rig: CameraRig, seed: int, index: int,
                    min_vehicles: int = 1, max_vehicles: int = 25) -> Sample:
    """Sample, render and annotate image ``index`` of the dataset with seed ``seed``."""
    rng = sample_rng(seed, index)
    cam = rig.intrinsics
    scenario = lay.SCENARIOS[int(rng.integers(len(lay.SCENARIOS)))]
    road = lay.sample_road(rng, scenario)
    env = bgm.sample_environment(rng)
    ego_lane = int(rng.integers(road.lanes_ego))
    cam_y = road.lane_center(ego_lane) + float(rng.normal(0, 0.3))
    cam_yaw = float(rng.normal(0, np.radians(3)))
    pitch = np.radians(rig.pitch_deg + float(rng.normal(0, 1.0)))
    roll = float(rng.normal(0, np.radians(0.7)))
    h = rig.height_m + float(rng.normal(0, 0.05))
    Twc = T_world_from_cam(0.0, cam_y, h, cam_yaw, pitch, roll)
    Tcw = invert_T(Twc)
    n_target = int(rng.integers(min_vehicles, max_vehicles + 1))
    specs = [shapes.sample(rng, env.night) for _ in range(n_target + 4)]
    dims = [(float(s.dims[0]), float(s.dims[1])) for s in specs]
    places = lay.place_vehicles(rng, road, scenario, dims, (0.0, cam_y), cam_yaw, np.radians(cam.hfov_deg))
    vehicles: list[tuple[VehicleSpec, lay.Placement, np.ndarray, np.ndarray]] = []
    for p in places:
        if len(vehicles) >= n_target:
            break
        spec = specs[p.extra["index"]]
        posed = pose_in_view(spec, p, Tcw, cam)
        if posed is not None:
            vehicles.append((spec, p, *posed))
    bg = bgm.build_background(rng, road, -20.0, 320.0)
    rgb, labels, out, sinfo = render_annotated(shapes, rig, vehicles, Twc, bg, env, road, rng)
    return Sample(index=index, seed=seed, rig=rig, rgb=rgb, labels=labels, vehicles=out, T_world_from_cam=Twc,
                  road=road, scenario=scenario, env=env, sensor_info=sinfo)


def render_annotated(shapes: ShapeSource, rig: CameraRig, vehicles: list, Twc: np.ndarray, bg, env, road,
                     rng: np.random.Generator, sensor_setup: SensorSetup | None = None):
    """Render posed vehicles ``[(spec, placement, T_world_from_vehicle, T_cam_from_vehicle), ...]`` in
    the background; returns (rgb, labels, [VehicleLabel], sensor info). Vehicles with no visible
    pixel are dropped; ``VehicleLabel.placement.extra['index']`` keeps the caller's index.
    ``sensor_setup``: gain, blur and vignetting (drawn from ``rng`` when None)."""
    cam = rig.intrinsics
    Tcw = invert_T(Twc)
    bg_cam = transform_points(Tcw, bg.vertices)
    rv = [RenderVehicle(mesh=s.mesh, T_cam_from_vehicle=Tc, appearance=s.appearance) for s, _, _, Tc in vehicles]
    geo = SceneGeometry(cam, rv, bg_cam, bg.faces)
    ids = geo.rasterize()
    hits = geo.hits(ids)
    labels = geo.labels(hits)
    counts = np.bincount(labels.instance.reshape(-1), minlength=len(rv) + 1)
    keep = [k for k in range(len(rv)) if counts[k + 1] > 0]
    if len(keep) < len(rv):  # renumber so instance ids are 1..N without gaps
        remap = np.zeros(len(rv) + 1, np.uint16)
        remap[[k + 1 for k in keep]] = np.arange(1, len(keep) + 1)
        labels.instance = remap[labels.instance]
    heights = np.array([s.dims[2] for s, _, _, _ in vehicles] or [1.5])
    radiance = shade(geo, hits, labels, shapes.look, bg, env, road, Twc, heights, rng)
    rgb, sinfo = sensor(radiance, env, rng, sensor_setup)
    out: list[VehicleLabel] = []
    inst = labels.instance
    boxes = []
    for k in keep:
        vc = geo.cam_vertices[k]
        pu = vc[:, 0] / vc[:, 2] * cam.fx + cam.cx
        pv = vc[:, 1] / vc[:, 2] * cam.fy + cam.cy
        boxes.append((float(pu.min()), float(pv.min()), float(pu.max()), float(pv.max())))
    silhouettes = _full_silhouettes([(geo.cam_vertices[k], vehicles[k][0].mesh.faces) for k in keep], cam, boxes)
    for new_id, k in enumerate(keep, start=1):
        spec, p, Tw, Tc = vehicles[k]
        box_full = boxes[new_id - 1]
        full_px, in_px = silhouettes[new_id - 1]
        x1, y1 = max(math.floor(box_full[0]), 0), max(math.floor(box_full[1]), 0)
        x2, y2 = min(math.ceil(box_full[2]) + 1, cam.width), min(math.ceil(box_full[3]) + 1, cam.height)
        rr, cc = np.nonzero(inst[y1:y2, x1:x2] == new_id)
        vis = int(counts[k + 1])
        box_vis = (float(cc.min() + x1), float(rr.min() + y1), float(cc.max() + x1), float(rr.max() + y1))
        in_px = max(in_px, float(vis))
        vv = spec.mesh.vertices.astype(np.float64)
        kp3 = np.asarray(shapes.model.keypoints(spec.mesh.vertices), np.float64)
        kpc = transform_points(Tc, kp3)
        kp2 = kpc[:, :2] / kpc[:, 2:3] * [cam.fx, cam.fy] + [cam.cx, cam.cy]
        kvis = np.zeros(len(kp3), bool)
        for j, (u, v) in enumerate(kp2):
            c, r = round(u), round(v)
            if 0 <= c < cam.width and 0 <= r < cam.height and kpc[j, 2] > 0:
                kvis[j] = inst[r, c] == new_id and abs(labels.depth[r, c] - kpc[j, 2]) < 0.05 + 0.01 * kpc[j, 2]
        out.append(VehicleLabel(
            instance_id=new_id, spec=spec, T_cam_from_vehicle=Tc, T_world_from_vehicle=Tw, placement=p,
            visible_px=vis, full_px=full_px, in_image_px=in_px, box_visible=box_vis, box_full=box_full,
            box_lo=vv.min(0), box_hi=vv.max(0), keypoints_3d=kp3, keypoints_2d=kp2, keypoints_visible=kvis))
    return rgb, labels, out, sinfo


# ----------------------------------------------------------------------------------------------
# Per-vehicle derived quantities (used by the writers)
# ----------------------------------------------------------------------------------------------


def box3d_corners_cam(v: VehicleLabel) -> np.ndarray:
    """(8, 3) corners of the vehicle's 3D box in the camera frame (order: x+-, y+-, z bottom then top)."""
    lo, hi = v.box_lo, v.box_hi
    c = np.array([[x, y, z] for z in (lo[2], hi[2]) for x, y in ((hi[0], hi[1]), (lo[0], hi[1]),
                                                                   (lo[0], lo[1]), (hi[0], lo[1]))])
    return transform_points(v.T_cam_from_vehicle, c)


def kitti_fields(v: VehicleLabel, cam: CameraIntrinsics) -> dict:
    """KITTI label fields: bottom centre of the mesh box in the camera frame, h w l, ry, alpha, box."""
    lo, hi = v.box_lo, v.box_hi
    bottom = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
    loc = transform_points(v.T_cam_from_vehicle, bottom[None])[0]
    _, ry = T_cam_from_vehicle_to_kitti(v.T_cam_from_vehicle)
    alpha = ry - math.atan2(loc[0], loc[2])
    alpha = (alpha + math.pi) % (2 * math.pi) - math.pi
    x1, y1, x2, y2 = v.box_full
    bbox = (max(x1, 0.0), max(y1, 0.0), min(x2, cam.width - 1.0), min(y2, cam.height - 1.0))
    dims = hi - lo
    kitti_type = KITTI_CLASS[v.spec.vehicle_type] if v.spec.template == "car" else "Truck"
    return {"type": kitti_type, "truncated": v.truncation, "occluded": v.kitti_occluded,
            "alpha": alpha, "bbox": bbox, "dimensions": (float(dims[2]), float(dims[1]), float(dims[0])),
            "location": tuple(float(c) for c in loc), "rotation_y": ry}


R_APOLLO_CAR_FROM_VEHICLE = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
"""ApolloCar3D car-model axes (as the dataset-api renders them: x right, y down, z forward) from the
project's vehicle axes (x forward, y left, z up)."""


def euler_from_R_apollo(R: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) with R = Rz(yaw) Ry(pitch) Rx(roll) (ApolloScape dataset-api convention)."""
    sy = math.hypot(R[0, 0], R[1, 0])
    if sy > 1e-6:
        roll = math.atan2(R[2, 1], R[2, 2])
        pitch = math.atan2(-R[2, 0], sy)
        yaw = math.atan2(R[1, 0], R[0, 0])
    else:
        roll = math.atan2(-R[1, 2], R[1, 1])
        pitch = math.atan2(-R[2, 0], sy)
        yaw = 0.0
    return roll, pitch, yaw


def apollo_pose(v: VehicleLabel) -> list[float]:
    """[roll, pitch, yaw, x, y, z]: the ApolloCar3D-style car frame (origin at the 3D box centre)."""
    R = v.T_cam_from_vehicle[:3, :3] @ R_APOLLO_CAR_FROM_VEHICLE.T
    ctr = (v.box_lo + v.box_hi) / 2
    t = transform_points(v.T_cam_from_vehicle, ctr[None])[0]
    return [*euler_from_R_apollo(R), *(float(c) for c in t)]


def _r6(a) -> list[float]:
    # tolist() first: rounding Python floats is several times faster than numpy scalars.
    return [round(x, 6) for x in np.asarray(a, np.float64).reshape(-1).tolist()]


def vehicle_json(v: VehicleLabel, cam: CameraIntrinsics, keypoint_names) -> dict:
    r6 = _r6
    Tc = v.T_cam_from_vehicle
    kp3 = np.asarray(v.keypoints_3d, np.float64).reshape(-1, 3)
    kpc = transform_points(Tc, kp3) if len(kp3) else kp3
    kf = kitti_fields(v, cam)
    # Only heavy vehicles name their template: the files of car-only datasets are unchanged.
    heavy = {} if v.spec.template == "car" else {"template": v.spec.template}
    return {
        **heavy,
        "instance_id": v.instance_id,
        "type": v.spec.vehicle_type,
        "kitti_type": kf["type"],
        "shape_coeffs": None if v.spec.coeffs is None else r6(v.spec.coeffs),
        "cad_source": v.spec.cad_source,
        "T_cam_from_vehicle": [r6(row) for row in Tc],
        "translation_cam": r6(Tc[:3, 3]),
        "quaternion_xyzw_cam": r6(quat_from_matrix(Tc[:3, :3])),
        "T_world_from_vehicle": [r6(row) for row in v.T_world_from_vehicle],
        "dimensions_lwh": r6(v.box_hi - v.box_lo),
        "box3d_vehicle_min": r6(v.box_lo),
        "box3d_vehicle_max": r6(v.box_hi),
        "box3d_corners_cam": [r6(c) for c in box3d_corners_cam(v)],
        "box2d_visible_xyxy": r6(v.box_visible),
        "box2d_full_xyxy": r6(v.box_full),
        "visible_px": v.visible_px,
        "full_px": round(v.full_px, 3),
        "in_image_px": round(v.in_image_px, 3),
        "occlusion": round(v.occlusion, 6),
        "truncation": round(v.truncation, 6),
        "kitti": {"truncated": round(kf["truncated"], 2), "occluded": kf["occluded"], "alpha": round(kf["alpha"], 6),
                  "bbox": [round(b, 2) for b in kf["bbox"]], "dimensions_hwl": r6(kf["dimensions"]),
                  "location": r6(kf["location"]), "rotation_y": round(kf["rotation_y"], 6)},
        "apollo_pose": r6(apollo_pose(v)),
        "keypoints": [{"name": n, "xyz_vehicle": [round(c, 6) for c in p3], "xyz_cam": [round(c, 6) for c in pc],
                       "uv": [round(c, 6) for c in p2], "visible": bool(vis)}
                      for n, p3, pc, p2, vis in zip(keypoint_names, kp3.tolist(), kpc.tolist(),
                                                     np.asarray(v.keypoints_2d, np.float64).reshape(-1, 2).tolist(),
                                                     v.keypoints_visible)],
        "role": v.placement.role,
        "speed_mps": round(v.placement.speed, 4),
        "appearance": v.spec.appearance.to_json(),
    }
