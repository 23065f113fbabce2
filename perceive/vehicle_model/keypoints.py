"""Named 3D keypoints of the template, each a template vertex (so they move with the shape).

Keypoints sit on grid nodes chosen by their role (corners of the lights, the windshields, the
plates, the door seams; wheel hubs and contact points; mirror tips), so they mean the same
thing on every vehicle of the library and on every PCA shape. Left/right pairs are mirror images
(``mirror_vertex`` maps one to the other). The default template has 56.
"""

from __future__ import annotations

import numpy as np

from perceive.vehicle_model.template import WHEEL_PARTS, GridTopology, mirror_vertex_cells


def _j_of(s: float, ny: int) -> int:
    """Grid column across the width for s in [-1, 1] (-1 right, +1 left)."""
    return (round((s + 1) / 2 * ny))


def _k_of(t: float, kb: int) -> int:
    """Grid row of the lower band for t in [0, 1] (sill to beltline)."""
    return (round(t * kb))


def keypoint_table(topo: GridTopology) -> list[tuple[str, int]]:
    """(name, vertex index) for every keypoint, in a fixed order."""
    vid, nx, ny, nz, kb = topo.vid, topo.nx, topo.ny, topo.nz, topo.kb
    a1, a2, a3, a4, a5 = topo.a
    out: list[tuple[str, int]] = []
    sides = (("left", ny), ("right", 0))

    def lr(s: float, side: str) -> int:
        return _j_of(s if side == "left" else -s, ny)

    # Front face: headlight corners (the headlight region of the prior atlas), plate, grille.
    for side, _ in sides:
        for edge, s in (("outer", 0.93), ("inner", 0.5)):
            for vert, t in (("top", 0.95), ("bottom", 0.62)):
                out.append((f"headlight_{side}_{edge}_{vert}", int(vid[0, lr(s, side), _k_of(t, kb)])))
    out.append(("grille_centre", int(vid[0, ny // 2, _k_of(0.75, kb)])))
    out.append(("front_plate_centre", int(vid[0, ny // 2, _k_of(0.31, kb)])))
    for side, j in sides:
        out.append((f"front_bumper_{side}_bottom", int(vid[0, j, 0])))
        out.append((f"hood_front_{side}", int(vid[0, j, nz])))
    # Top: windshield and rear-window corners, roof centre, trunk rear corners.
    for side, j in sides:
        out.append((f"windshield_bottom_{side}", int(vid[a1, j, nz])))
        out.append((f"windshield_top_{side}", int(vid[a2, j, nz])))
        out.append((f"rear_window_top_{side}", int(vid[a4, j, nz])))
        out.append((f"rear_window_bottom_{side}", int(vid[a5, j, nz])))
        out.append((f"trunk_rear_{side}", int(vid[nx, j, nz])))
    out.append(("roof_centre", int(vid[(a2 + a4) // 2, ny // 2, nz])))
    # Sides: mirror tips, door-seam tops (B/C pillar), door bottom corners.
    (mi, mk), _ = mirror_vertex_cells(topo)
    for side, j in sides:
        out.append((f"mirror_tip_{side}", int(vid[mi, j, mk])))
        out.append((f"door_front_top_{side}", int(vid[a1, j, kb])))
        out.append((f"door_rear_top_{side}", int(vid[a3, j, nz])))
        out.append((f"sill_front_{side}", int(vid[a1, j, 0])))
        out.append((f"sill_rear_{side}", int(vid[a3, j, 0])))
    # Rear face: tail-light corners, plate, bumper corners.
    for side, _ in sides:
        for edge, s in (("outer", 0.95), ("inner", 0.55)):
            for vert, t in (("top", 0.97), ("bottom", 0.6)):
                out.append((f"taillight_{side}_{edge}_{vert}", int(vid[nx, lr(s, side), _k_of(t, kb)])))
    out.append(("rear_plate_centre", int(vid[nx, ny // 2, _k_of(0.62, kb)])))
    for side, j in sides:
        out.append((f"rear_bumper_{side}_bottom", int(vid[nx, j, 0])))
    # Wheels: hub centre (outer face), contact point, top of the tyre.
    n = topo.config.wheel_segments
    for w, part in enumerate(WHEEL_PARTS):
        b = topo.wheel_offset[w]
        out.append((f"{part}_centre", b + 2 * n))
        out.append((f"{part}_contact", b + 0))
        out.append((f"{part}_top", b + n // 2))
    names = [n for n, _ in out]
    if len(set(names)) != len(names):
        raise AssertionError("duplicate keypoint names")
    if len({v for _, v in out}) != len(out):
        raise AssertionError("two keypoints share a vertex; the grid is too coarse")
    return out


def mirror_name(name: str) -> str:
    """Name of the mirrored keypoint ('left' <-> 'right'); unchanged for centre-line keypoints."""
    if "left" in name:
        return name.replace("left", "right")
    if "right" in name:
        return name.replace("right", "left")
    return name


def keypoint_arrays(topo: GridTopology) -> tuple[tuple[str, ...], np.ndarray]:
    table = keypoint_table(topo)
    return tuple(n for n, _ in table), np.array([v for _, v in table], dtype=np.int32)
