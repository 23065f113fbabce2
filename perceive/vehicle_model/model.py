"""The deformable vehicle model: template (topology, parts, UV atlas, mirror map, keypoints) plus
the PCA shape basis, and the shipped default (``perceive/data/vehicle_model_v1.npz``).

The template is rebuilt from code (deterministic, under a second, cached); the basis file stores the
template's fingerprint (vertex and face counts, a hash of faces and parts) so a basis built for
another template resolution or an older template is refused with a clear message.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.log import get_logger
from core.types import NUM_PARTS, PART_NAMES, VEHICLE_TYPES, VehicleMesh, _freeze_fields
from perceive.vehicle_model import atlas as _atlas
from perceive.vehicle_model.basis import (
    BasisFileError,
    ShapeBasis,
    build_basis,
    load_basis,
    reconstruction_errors,
)
from perceive.vehicle_model.keypoints import keypoint_arrays
from perceive.vehicle_model.library import holdout_split, sample_library
from perceive.vehicle_model.template import (
    DEFAULT,
    GridTopology,
    TemplateConfig,
    box_vertex_mask,
    build_topology,
    orient_faces,
    reference_params,
    vehicle_vertices,
)

log = get_logger(__name__)

DEFAULT_BASIS_PATH = Path(__file__).resolve().parents[1] / "data" / "vehicle_model_v1.npz"
DEFAULT_VERSION = "vehicle_model_v1"
DEFAULT_SEED = 0
DEFAULT_PER_TYPE = 30
DEFAULT_VARIANCE = 0.98


@dataclass(frozen=True)
class Template:
    """The part-labelled template mesh and everything tied to its topology."""

    mesh: VehicleMesh
    """The mean shape (vehicle frame, metres) with the template's faces, parts and UVs. Built from
    code it is the reference vehicle; :func:`load_default_model` replaces it by the basis mean."""
    mirror_vertex: np.ndarray
    """(V,) int32 index of the left/right mirror image of each vertex (y -> -y); an involution."""
    mirror_part: np.ndarray
    """(18,) int16 part index of each part's mirror image (itself for centre-line parts)."""
    mirror_face: np.ndarray
    """(F,) int32 index of each face's mirror image."""
    keypoint_names: tuple[str, ...]
    """Names of the 3D keypoints (left/right pairs are mirror images)."""
    keypoint_vertex: np.ndarray
    """(Kp,) int32 template vertex of each keypoint."""
    prior_atlas: np.ndarray
    """(H, W, 3) uint8 RGB prior appearance per texel (paint, glass, tyre, lights, ...)."""
    atlas_part: np.ndarray
    """(H, W) int16 part index per texel, -1 outside the charts."""
    atlas_size: int
    """H = W of the atlas, texels."""
    face_material: np.ndarray
    """(F,) uint8 index into template.MATERIAL_NAMES of each face's prior material."""
    box_vertex_mask: np.ndarray
    """(V,) bool: vertices that define the 3D box (mirrors excluded)."""
    vertex_component: np.ndarray
    """(V,) int8 connected component: 0 body, 1..4 wheels in WHEEL_PARTS order."""
    texels_per_metre: float
    """Texel density of the atlas on the reference shape."""
    config: TemplateConfig
    """Resolution the template was built with."""

    def __post_init__(self) -> None:
        _freeze_fields(self, {"mirror_vertex": np.int32, "mirror_part": np.int16, "mirror_face": np.int32,
                              "keypoint_vertex": np.int32, "prior_atlas": np.uint8, "atlas_part": np.int16,
                              "face_material": np.uint8, "box_vertex_mask": bool,
                              "vertex_component": np.int8})
        object.__setattr__(self, "keypoint_names", tuple(self.keypoint_names))

    @property
    def num_vertices(self) -> int:
        return int(self.mesh.vertices.shape[0])

    @property
    def num_faces(self) -> int:
        return int(self.mesh.faces.shape[0])

    def fingerprint(self) -> dict:
        """Identity of the topology: a basis is valid only for a template with the same one."""
        h = hashlib.sha256()
        h.update(np.ascontiguousarray(self.mesh.faces, np.int32).tobytes())
        h.update(np.ascontiguousarray(self.mesh.face_part, np.int16).tobytes())
        return {"vertices": self.num_vertices, "faces": self.num_faces, "topology_sha256": h.hexdigest()}


def _mirror_parts() -> np.ndarray:
    out = np.arange(NUM_PARTS, dtype=np.int16)
    for i, n in enumerate(PART_NAMES):
        if "left" in n:
            out[i] = PART_NAMES.index(n.replace("left", "right"))
        elif "right" in n:
            out[i] = PART_NAMES.index(n.replace("right", "left"))
    return out


def _mirror_faces(faces: np.ndarray, mirror_vertex: np.ndarray) -> np.ndarray:
    key = {tuple(sorted(f)): i for i, f in enumerate(faces.tolist())}
    mf = np.array([key.get(tuple(sorted(mirror_vertex[f])), -1) for f in faces.tolist()], dtype=np.int32)
    if np.any(mf < 0):
        raise AssertionError("template faces are not mirror symmetric")
    return mf


@functools.lru_cache(maxsize=4)
def topology(config: TemplateConfig = DEFAULT) -> GridTopology:
    """Cached grid topology of ``config``."""
    return build_topology(config)


@functools.lru_cache(maxsize=4)
def build_template(config: TemplateConfig = DEFAULT) -> Template:
    """Build the template for ``config`` from code (deterministic; cached)."""
    topo = topology(config)
    ref = vehicle_vertices(reference_params(), topo)
    faces = orient_faces(topo, ref)
    uv, uv_faces, ppm = _atlas.build_uv(topo, faces, topo.face_part, ref)
    part_map, prior = _atlas.part_and_prior_atlas(uv, uv_faces, topo.face_part, topo.face_material,
                                                  config.atlas_size, config.gutter_texels)
    names, kp = keypoint_arrays(topo)
    comp = np.zeros(topo.n_vertices, dtype=np.int8)
    per_wheel = 3 * config.wheel_segments + 2
    for w, b in enumerate(topo.wheel_offset):
        comp[b:b + per_wheel] = w + 1
    mesh = VehicleMesh(vertices=ref, faces=faces, face_part=topo.face_part, uv=uv, uv_faces=uv_faces)
    return Template(
        mesh=mesh, mirror_vertex=topo.mirror_vertex, mirror_part=_mirror_parts(),
        mirror_face=_mirror_faces(faces, topo.mirror_vertex), keypoint_names=names, keypoint_vertex=kp,
        prior_atlas=prior, atlas_part=part_map, atlas_size=config.atlas_size,
        face_material=topo.face_material, box_vertex_mask=box_vertex_mask(topo), vertex_component=comp,
        texels_per_metre=float(ppm), config=config)


class VehicleModel:
    """Template + shape basis: shapes from PCA coefficients, their meshes, boxes and keypoints."""

    def __init__(self, template: Template, basis: ShapeBasis) -> None:
        if basis.num_vertices != template.num_vertices:
            raise BasisFileError(f"the basis has {basis.num_vertices} vertices, the template "
                                 f"{template.num_vertices}: it was built for another template resolution")
        self.template = template
        self.basis = basis

    @property
    def num_components(self) -> int:
        return self.basis.num_components

    def vertices(self, coeffs: np.ndarray | None = None) -> np.ndarray:
        """(V, 3) float32 shape M(s) for (r,) coefficients in units of sigma (None: the mean).
        (N, r) coefficients give (N, V, 3)."""
        if coeffs is None:
            return np.array(self.basis.mean_vertices)
        return self.basis.vertices(coeffs)

    def mesh(self, coeffs: np.ndarray | None = None) -> VehicleMesh:
        """The template mesh with the vertices of M(s)."""
        return dataclasses.replace(self.template.mesh, vertices=self.vertices(coeffs))

    def shape_jacobian(self) -> np.ndarray:
        """(V, 3, r) float32 d vertices / d s: M(s) is linear, so this is sigma_k * p_k for every s."""
        return np.ascontiguousarray(np.transpose(self.basis.directions * self.basis.stds[:, None, None], (1, 2, 0)))

    def dimensions(self, vertices: np.ndarray) -> np.ndarray:
        """(3,) float32 length, width, height (metres) of the box of (V, 3) vertices, mirrors excluded
        ((..., V, 3) gives (..., 3))."""
        v = np.asarray(vertices)[..., self.template.box_vertex_mask, :]
        return (v.max(-2) - v.min(-2)).astype(np.float32)

    def keypoints(self, vertices: np.ndarray) -> np.ndarray:
        """(Kp, 3) keypoint positions of (V, 3) vertices ((..., V, 3) gives (..., Kp, 3))."""
        return np.asarray(vertices)[..., self.template.keypoint_vertex, :]

    def type_index(self, vehicle_type: str) -> int:
        if vehicle_type not in VEHICLE_TYPES:
            raise ValueError(f"unknown vehicle type {vehicle_type!r}; expected one of {VEHICLE_TYPES}")
        return VEHICLE_TYPES.index(vehicle_type)

    def type_mean_coeffs(self, vehicle_type: str) -> np.ndarray:
        """(r,) float32 mean coefficients of a type (its prior shape)."""
        return np.array(self.basis.type_mean_coeffs[self.type_index(vehicle_type)])

    def sample_coeffs(self, vehicle_type: str, rng: np.random.Generator, clip: float = 3.0) -> np.ndarray:
        """(r,) float32 coefficients drawn from the type's prior: independent normals per component
        with the type's mean and std, clipped to +-``clip`` sigma of the whole basis."""
        t = self.type_index(vehicle_type)
        mu = self.basis.type_mean_coeffs[t].astype(np.float64)
        sd = self.basis.type_std_coeffs[t].astype(np.float64)
        s = mu + sd * rng.standard_normal(self.num_components)
        return np.clip(s, -clip, clip).astype(np.float32)


def check_basis_matches(basis: ShapeBasis, template: Template, source: str) -> None:
    """BasisFileError unless ``basis`` was built for ``template``'s topology."""
    fp = basis.info.get("template")
    mine = template.fingerprint()
    if fp is not None and fp != mine:
        raise BasisFileError(f"basis {source} was built for another template ({fp.get('vertices')} vertices, "
                             f"topology {str(fp.get('topology_sha256'))[:12]}...) than this code's "
                             f"({mine['vertices']} vertices, {mine['topology_sha256'][:12]}...); rebuild it "
                             "with `permo template build-basis`")
    if basis.num_vertices != template.num_vertices:
        raise BasisFileError(f"basis {source} has {basis.num_vertices} vertices, the template "
                             f"{template.num_vertices}: it was built for another template")


def load_model(path: str | os.PathLike, config: TemplateConfig = DEFAULT) -> VehicleModel:
    """Model from a basis file, with the template (rebuilt from code) set to the basis mean."""
    basis = load_basis(path)
    cfg_json = basis.info.get("template_config")
    if cfg_json is not None and cfg_json != config.to_dict():
        config = TemplateConfig(**cfg_json)
    template = build_template(config)
    check_basis_matches(basis, template, os.fspath(path))
    mean_mesh = dataclasses.replace(template.mesh, vertices=basis.mean_vertices)
    return VehicleModel(dataclasses.replace(template, mesh=mean_mesh), basis)


@functools.lru_cache(maxsize=1)
def load_default_model() -> VehicleModel:
    """The shipped model (``perceive/data/vehicle_model_v1.npz``), loaded once per process."""
    return load_model(DEFAULT_BASIS_PATH)


# --------------------------------------------------------------------------------------------
# Building the shipped basis from the procedural library
# --------------------------------------------------------------------------------------------


def library_vertex_sets(config: TemplateConfig = DEFAULT, per_type: int = DEFAULT_PER_TYPE,
                        seed: int = DEFAULT_SEED):
    """(library, (N, V, 3) float64 vertices) of the procedural library on ``config``'s topology."""
    lib = sample_library(per_type=per_type, seed=seed)
    topo = topology(config)
    verts = np.stack([vehicle_vertices(v.params, topo) for v in lib])
    return lib, verts


def build_library_basis(config: TemplateConfig = DEFAULT, per_type: int = DEFAULT_PER_TYPE,
                        seed: int = DEFAULT_SEED, variance: float = DEFAULT_VARIANCE,
                        holdout_every: int = 10, version: str = DEFAULT_VERSION) -> ShapeBasis:
    """PCA basis of the procedural library; every ``holdout_every``-th vehicle of each type is kept
    out of the PCA and its reconstruction error recorded in ``info``."""
    lib, verts = library_vertex_sets(config, per_type, seed)
    train, held = holdout_split(lib, holdout_every)
    types = [lib[i].vehicle_type for i in train]
    template = build_template(config)
    info = {"builder": "perceive.vehicle_model.model.build_library_basis", "source": "procedural library",
            "seed": seed, "per_type": per_type, "holdout_every": holdout_every,
            "num_library": len(lib), "num_train": len(train), "num_heldout": len(held),
            "template": template.fingerprint(), "template_config": config.to_dict()}
    basis = build_basis(verts[train], types, variance=variance, version=version, info=info,
                        box_vertex_mask=template.box_vertex_mask)
    if held:
        err = reconstruction_errors(basis, verts[held])
        held_info = {"mean": float(err.mean() * 1000), "max": float(err.max() * 1000),
                     "rms": float(np.sqrt((err ** 2).mean()) * 1000),
                     "per_vehicle_mean_max": float(err.mean(1).max() * 1000)}
        basis = dataclasses.replace(basis, info={**basis.info, "heldout_error_mm": held_info})
    log.debug("basis: r=%d, explained %.4f", basis.num_components, basis.explained_variance_ratio.sum())
    return basis


def info_dict(model: VehicleModel) -> dict:
    """Summary used by ``permo template info``."""
    t, b = model.template, model.basis
    mesh = t.mesh
    parts = []
    for i, name in enumerate(PART_NAMES):
        f = mesh.faces[mesh.face_part == i]
        parts.append({"index": i, "name": name, "vertices": len(np.unique(f)), "faces": len(f),
                      "mirror": PART_NAMES[int(t.mirror_part[i])]})
    comp_names = ["body"] + [n for n in PART_NAMES if n.startswith("wheel_")]
    comps = []
    for c, name in enumerate(comp_names):
        vsel = t.vertex_component == c
        fsel = vsel[mesh.faces[:, 0]]
        comps.append({"name": name, "vertices": int(vsel.sum()), "faces": int(fsel.sum())})
    dims = model.dimensions(model.vertices())
    return {
        "version": b.version,
        "vertices": t.num_vertices, "faces": t.num_faces, "uv_vertices": len(mesh.uv),
        "components": comps, "parts": parts,
        "keypoints": {"count": len(t.keypoint_names), "names": list(t.keypoint_names)},
        "atlas": {"size": t.atlas_size, "texels_per_metre": round(t.texels_per_metre, 2),
                  "coverage": float((t.atlas_part >= 0).mean())},
        "template_config": t.config.to_dict(),
        "explained_variance": {
            "r": b.num_components, "ratio": [float(x) for x in b.explained_variance_ratio],
            "cumulative": float(np.sum(b.explained_variance_ratio)),
            "target": b.info.get("variance_target"), "stds_m": [float(x) for x in b.stds]},
        "mean_dimensions_lwh_m": [float(x) for x in dims],
        "types": [{"name": ty, "train_shapes": b.info.get("type_counts", {}).get(ty),
                   "dims_mean_lwh_m": [float(x) for x in b.type_dims_mean[i]],
                   "dims_std_lwh_m": [float(x) for x in b.type_dims_std[i]]}
                  for i, ty in enumerate(VEHICLE_TYPES)],
        "basis_info": {k: v for k, v in b.info.items() if k not in ("template_config",)},
    }


def info_json(model: VehicleModel) -> str:
    return json.dumps(info_dict(model), indent=2)
