"""Regenerate docs/images/blender_scene.png: a scripted traffic scene exported as one flattened USD
layer, opened in Blender (bpy) and rendered in a new environment (asphalt, sky, sun).

    .venv/bin/python docs/images/make_blender_scene.py [--out docs/images/blender_scene.png]

Vehicles are the shipped vehicle model's type-mean shapes with its prior atlas (paint recoloured per
vehicle) when perceive.vehicle_model is available, else the toy car of the test fixtures. Until the capture
pipeline runs end to end the trajectories are scripted, not captured.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
sys.path[:0] = [str(REPO), str(REPO / "tests" / "scenes")]

from export_fixtures import (
    R_WORLD_FROM_CAM_FORWARD_X,
    arc_track,
    straight_track,
    toy_car_mesh,
    toy_car_texture,
)

from core.geometry import make_T, rot_y
from core.types import CameraIntrinsics, TrafficScene, VehicleTexture
from scenes.export import export_scene

PAINT = [(150, 20, 24), (30, 70, 150), (210, 210, 205), (40, 40, 44), (200, 150, 30)]


def vehicle_looks(n: int):
    """n (mesh, texture, type) looks: the shipped model's type-mean shapes with the prior atlas
    (paint recoloured) when perceive.vehicle_model is available, else the toy car of the fixtures."""
    types = ["notchback", "suv", "hatchback", "van", "pickup", "mpv", "coupe"]
    try:
        from perceive.vehicle_model import load_default_model

        model = load_default_model()
        prior = model.template.prior_atlas
        grey = np.all(np.abs(prior.astype(int) - (150, 152, 158)) < 4, axis=-1)  # the prior's paint texels
        looks = []
        for i in range(n):
            atlas = prior.copy()
            atlas[grey] = PAINT[i % len(PAINT)]
            tex = VehicleTexture(atlas=atlas, confidence=np.ones(grey.shape, np.float32),
                                 source=np.ones(grey.shape, np.uint8))
            vtype = types[i % len(types)]
            looks.append((model.mesh(model.type_mean_coeffs(vtype)), tex, vtype))
        return looks
    except ImportError:
        return [(toy_car_mesh(), toy_car_texture(PAINT[i % len(PAINT)]), "suv") for i in range(n)]


def scripted_scene() -> TrafficScene:
    fps, frames = 10.0, np.arange(40)
    looks = vehicle_looks(5)

    def dress(track, i):
        mesh, tex, vtype = looks[i]
        lwh = np.ptp(np.asarray(mesh.vertices, np.float64), axis=0)
        return replace(track, mesh=mesh, texture=tex, dimensions_lwh=lwh, vehicle_type=vtype)

    tracks = (
        dress(straight_track(1, frames, fps, start_xy=(11.0, 0.0), speed=6.0), 0),  # lead car, our lane
        dress(straight_track(2, frames, fps, start_xy=(45.0, 3.6), speed=9.0, heading=np.pi), 1),  # oncoming
        dress(arc_track(3, frames[8:], fps, centre=(26.0, -12.0), radius=9.0, omega=0.3, phase=np.pi / 2 + 0.9), 2),
        dress(straight_track(4, frames, fps, start_xy=(19.0, -3.9), speed=0.0), 3),  # parked
        dress(straight_track(5, frames, fps, start_xy=(30.0, -3.9), speed=0.0), 4),  # parked
    )
    cam = CameraIntrinsics(fx=560.0, fy=560.0, cx=319.5, cy=179.5, width=640, height=360)
    R = rot_y(np.radians(4.0)) @ R_WORLD_FROM_CAM_FORWARD_X  # turned 4 degrees about world y: looking down
    poses = np.stack([make_T(R, [0.6 * f / fps, 0.0, 1.6]) for f in frames])
    return TrafficScene(fps=fps, frame_indices=frames, camera=cam, T_world_from_cam=poses, tracks=tracks,
                        source="scripted street scene (docs picture)")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default=str(REPO / "docs" / "images" / "blender_scene.png"))
    p.add_argument("--width", type=int, default=480)
    p.add_argument("--samples", type=int, default=48)
    p.add_argument("--frame", type=int, default=22)
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as d:
        usd = export_scene(scripted_scene(), Path(d) / "scene.usd", flatten=True)[-1]
        cmd = [sys.executable, str(REPO / "scenes" / "blender_import.py"), str(usd), "--environment",
               "--render", str(Path(args.out).resolve()), "--frame", str(args.frame),
               "--resolution", str(args.width), "--samples", str(args.samples)]
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    print(args.out, Path(args.out).stat().st_size, "bytes")
    return 0


if __name__ == "__main__":
    sys.exit(main())
