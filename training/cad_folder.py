"""Every CAD mesh of a folder with the template aligned to it (paper appendix A): the shapes a basis
is built from (``permo basis``, docs/design.md#vehicle-model) and the CAD shapes of the synthetic data
(``permo synth images --cad``).

Vehicle types: ApolloCar3D's ``car_type`` maps SUV -> suv, 2x (two-box) -> hatchback,
3x (three-box) -> notchback; other files use a type named in the file name, else the default given.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.fsio import atomic_path
from core.log import get_logger, progress
from core.types import VEHICLE_TYPES
from training.cad_align import (
    AlignOptions,
    align_template_to_cad,
    surface_distance,
    underbody_faces,
)
from training.cad_io import find_cad_files, load_cad

log = get_logger(__name__)

APOLLO_TYPES = {"suv": "suv", "2x": "hatchback", "3x": "notchback"}
"""ApolloCar3D ``car_type`` (lower case) -> VEHICLE_TYPES."""


@dataclass(frozen=True)
class AlignedSet:
    """Every CAD mesh of a folder with the template aligned to it."""

    names: list[str]
    types: list[str]
    vertices: np.ndarray
    """(N, V, 3) float64 aligned template vertices."""
    stats: list[dict]
    """Per mesh: surface distances (metres), flipped faces, seconds."""
    cads: list
    """The loaded :class:`training.cad_io.CadMesh` objects (same order)."""


def vehicle_type_of(cad, default: str) -> str:
    """Our vehicle type for a CAD mesh (ApolloCar3D label, a type in the file name, else ``default``)."""
    if cad.car_type is not None:
        t = APOLLO_TYPES.get(cad.car_type.strip().lower())
        if t is not None:
            return t
        if cad.car_type.strip().lower() in VEHICLE_TYPES:
            return cad.car_type.strip().lower()
    stem = cad.name.lower()
    for t in VEHICLE_TYPES:
        if t in stem:
            return t
    return default


def align_folder(folder: str, template, up: str, forward: str, default_type: str, symmetric: bool = True,
                 samples: int = 20000) -> AlignedSet:
    """Load and align every CAD mesh in ``folder``; surface distances measured for each."""
    files = find_cad_files(folder)
    opts = AlignOptions(symmetric=symmetric)
    mesh = template.mesh
    names, types, verts, stats, cads = [], [], [], [], []
    for f in progress(files, total=len(files), desc="aligning", unit="mesh"):
        cad = load_cad(f, up=up, forward=forward)
        t0 = time.perf_counter()
        res = align_template_to_cad(mesh, cad, mirror=template.mirror_vertex, options=opts)
        secs = time.perf_counter() - t0
        full = surface_distance(res.vertices, mesh.faces, cad.vertices, cad.faces, samples=samples)
        keep = ~underbody_faces(res.vertices, mesh.faces, mesh.face_part)
        outer = surface_distance(res.vertices, mesh.faces, cad.vertices, cad.faces, samples=samples,
                                 cad_exterior_only=True)
        ext = surface_distance(res.vertices, mesh.faces, cad.vertices, cad.faces, samples=samples,
                               mesh_face_mask=keep)
        st = {"name": cad.name, "type": vehicle_type_of(cad, default_type), "seconds": round(secs, 2),
              "flipped_faces": res.flipped_faces, **full.as_dict(),
              "mesh_to_cad_mean_m_no_underbody": ext.mesh_to_cad_mean,
              "mesh_to_cad_p95_m_no_underbody": ext.mesh_to_cad_p95,
              "cad_to_mesh_mean_m_exterior": outer.cad_to_mesh_mean,
              "cad_to_mesh_p95_m_exterior": outer.cad_to_mesh_p95,
              "symmetric_mean_m_exterior": 0.5 * (outer.cad_to_mesh_mean + ext.mesh_to_cad_mean),
              "dimensions_lwh_m": [float(x) for x in cad.dimensions_lwh]}
        log.info("%-24s %5.1fs  CAD->aligned mean %5.1f p95 %5.1f mm (exterior %5.1f / %5.1f) | aligned->CAD "
                 "mean %5.1f p95 %5.1f mm (no underbody %5.1f / %5.1f) | symmetric mean %5.1f mm", cad.name, secs,
                 1000 * full.cad_to_mesh_mean, 1000 * full.cad_to_mesh_p95, 1000 * outer.cad_to_mesh_mean,
                 1000 * outer.cad_to_mesh_p95, 1000 * full.mesh_to_cad_mean,
                 1000 * full.mesh_to_cad_p95, 1000 * ext.mesh_to_cad_mean, 1000 * ext.mesh_to_cad_p95,
                 1000 * full.symmetric_mean)
        names.append(cad.name)
        types.append(st["type"])
        verts.append(res.vertices)
        stats.append(st)
        cads.append(cad)
    return AlignedSet(names, types, np.stack(verts), stats, cads)


def align_folder_cached(folder: str, template, up: str, forward: str, default_type: str, symmetric: bool = True,
                        cache: str | None = None) -> AlignedSet:
    """:func:`align_folder`, reusing ``cache`` (an .npz of aligned shapes) when it matches the
    folder's files, the template and the options; the cache is (re)written atomically otherwise."""
    key = json.dumps({"files": [f.name for f in find_cad_files(folder)], "template": template.fingerprint(),
                      "up": up, "forward": forward, "symmetric": symmetric,
                      "default_type": default_type}, sort_keys=True)
    if cache and Path(cache).is_file():
        try:
            with np.load(cache, allow_pickle=False) as z:
                if str(z["key"]) == key:
                    stats = json.loads(str(z["stats"]))
                    cads = [load_cad(f, up=up, forward=forward) for f in find_cad_files(folder)]
                    log.info("reusing the aligned shapes in %s", cache)
                    return AlignedSet([c.name for c in cads], [st["type"] for st in stats],
                                      np.asarray(z["vertices"], np.float64), stats, cads)
                log.info("cache %s was made for other inputs; aligning again", cache)
        except (OSError, KeyError, ValueError) as e:
            log.warning("cannot read cache %s (%s); aligning again", cache, e)
    aligned = align_folder(folder, template, up, forward, default_type, symmetric=symmetric)
    if cache:
        with atomic_path(cache) as tmp, open(tmp, "wb") as fh:
            np.savez_compressed(fh, key=np.array(key), vertices=aligned.vertices.astype(np.float32),
                                stats=np.array(json.dumps(aligned.stats)))
    return aligned
