"""rerun recording of a capture: camera, image, 2D boxes, part overlay, 3D boxes, meshes, trajectories.

Logging lives here, not in the algorithms: :func:`scenes.capture.capture` hands each frame's result
to :meth:`RerunLogger.log_frame` when a recording is requested. Entity layout (world Z up)::

    world/camera                 Transform3D (camera pose) + Pinhole (RDF, the OpenCV frame)
    world/camera/image           the frame, with image/boxes (2D) and image/parts (segmentation)
    world/vehicles/box           Boxes3D of the fitted vehicles (world frame)
    world/vehicles/v{k}/mesh     Mesh3D of each fitted vehicle
    world/tracks/track_{id}      LineStrips3D of each finished track (static)
"""

from __future__ import annotations

import numpy as np

from core.geometry import quat_from_matrix, transform_points
from perceive.dense_maps import part_map_from_dense
from perceive.viz import part_palette


class RerunLogger:
    """Thin state around a rerun recording (``mode``: 'spawn' or 'save:PATH')."""

    def __init__(self, mode: str, app_id: str = "permo-capture"):
        import rerun as rr

        self.rr = rr
        rr.init(app_id, spawn=False)
        self.save_path = self._tmp = None
        if mode == "spawn":
            rr.spawn()
        elif mode.startswith("save:"):
            from pathlib import Path

            from core.fsio import ensure_dir, part_path, remove_stale_parts

            self.save_path = Path(mode[5:])
            folder = ensure_dir(self.save_path.parent if str(self.save_path.parent) else ".")
            remove_stale_parts(folder)
            # Recorded to a temporary name and renamed on success, like every other output.
            self._tmp = part_path(self.save_path)
            self._tmp.touch(exist_ok=False)
            rr.save(str(self._tmp))
        else:
            raise ValueError(f"unknown rerun mode {mode!r}")
        rr.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        pal = part_palette()
        self.palette = [(int(i), tuple(int(c) for c in pal[i])) for i in range(len(pal))]
        rr.log("world/camera/image/parts", rr.AnnotationContext(
            [rr.AnnotationInfo(id=i, color=c) for i, c in self.palette]), static=True)

    def log_frame(self, frame, result, states, T_world_from_cam: np.ndarray) -> None:
        rr = self.rr
        rr.set_time("frame", sequence=int(frame.index))
        cam = frame.camera
        rr.log("world/camera", rr.Transform3D(translation=T_world_from_cam[:3, 3],
                                              quaternion=rr.Quaternion(xyzw=quat_from_matrix(T_world_from_cam[:3, :3]))))
        rr.log("world/camera", rr.Pinhole(focal_length=[cam.fx, cam.fy], principal_point=[cam.cx, cam.cy],
                                          width=cam.width, height=cam.height, camera_xyz=rr.ViewCoordinates.RDF))
        # JPEG in the recording: raw frames would make a minute of HD video several GB.
        rr.log("world/camera/image", rr.Image(np.asarray(frame.image)).compress(jpeg_quality=85))
        vehicles = result.perception.vehicles
        if vehicles:
            boxes = np.stack([tv.fit.detection.box_xyxy for tv in vehicles])
            rr.log("world/camera/image/boxes", rr.Boxes2D(array=boxes, array_format=rr.Box2DFormat.XYXY,
                                                          labels=[tv.fit.vehicle_type for tv in vehicles]))
            rr.log("world/camera/image/parts", rr.SegmentationImage(part_map_from_dense(list(result.dense), cam)))
            centers, halves, quats = [], [], []
            for k, tv in enumerate(vehicles):
                T = T_world_from_cam @ tv.fit.T_cam_from_vehicle
                L, W, H = (float(v) for v in tv.fit.dimensions_lwh)
                centers.append(transform_points(T, np.array([[0.0, 0.0, H / 2]]))[0])
                halves.append([L / 2, W / 2, H / 2])
                quats.append(rr.Quaternion(xyzw=quat_from_matrix(T[:3, :3])))
                mesh = tv.fit.mesh
                rr.log(f"world/vehicles/v{k}/mesh", rr.Mesh3D(vertex_positions=transform_points(T, mesh.vertices),
                                                             triangle_indices=mesh.faces,
                                                             vertex_colors=np.full((len(mesh.vertices), 3), 180, np.uint8)))
            rr.log("world/vehicles/box", rr.Boxes3D(centers=centers, half_sizes=halves, quaternions=quats,
                                                    labels=[f"{tv.fit.vehicle_type}" for tv in vehicles]))
        else:
            rr.log("world/vehicles/box", rr.Clear(recursive=False))

    def log_tracks(self, scene) -> None:
        rr = self.rr
        for t in scene.tracks:
            rr.log(f"world/tracks/track_{t.track_id}", rr.LineStrips3D([t.translations], labels=[f"track {t.track_id}"]),
                   static=True)

    def log_scene(self, scene) -> None:
        """A whole TrafficScene (captured or edited) on the frame timeline: camera pose, each
        vehicle's mesh posed per frame (cleared outside its life) and its trajectory."""
        rr = self.rr
        cam = scene.camera
        rr.log("world/camera", rr.Pinhole(focal_length=[cam.fx, cam.fy], principal_point=[cam.cx, cam.cy],
                                          width=cam.width, height=cam.height, camera_xyz=rr.ViewCoordinates.RDF),
               static=True)
        for t in scene.tracks:
            if not len(t.frame_indices):
                continue
            path = f"world/scene/track_{t.track_id}"
            mesh = t.mesh
            rr.log(f"{path}/mesh", rr.Mesh3D(vertex_positions=mesh.vertices, triangle_indices=mesh.faces,
                                             vertex_colors=np.full((len(mesh.vertices), 3), 180, np.uint8)),
                   static=True)
        self.log_tracks(scene)
        f0, f1 = int(scene.frame_indices[0]), int(scene.frame_indices[-1])
        for k, f in enumerate(scene.frame_indices):
            rr.set_time("frame", sequence=int(f))
            T = np.asarray(scene.T_world_from_cam[k])
            rr.log("world/camera", rr.Transform3D(translation=T[:3, 3], quaternion=rr.Quaternion(
                xyzw=quat_from_matrix(T[:3, :3]))))
        for t in scene.tracks:
            if not len(t.frame_indices):
                continue
            path = f"world/scene/track_{t.track_id}"
            first, last = int(t.frame_indices[0]), int(t.frame_indices[-1])
            if first > f0:  # hidden until the track starts (scale 0), then held between its samples
                rr.set_time("frame", sequence=f0)
                rr.log(path, rr.Transform3D(scale=0.0))
            for f, p, q in zip(t.frame_indices, t.translations, t.quaternions_xyzw):
                rr.set_time("frame", sequence=int(f))
                rr.log(path, rr.Transform3D(translation=p, quaternion=rr.Quaternion(xyzw=q), scale=1.0))
            if last < f1:
                rr.set_time("frame", sequence=last + 1)
                rr.log(path, rr.Transform3D(scale=0.0))

    def close(self, keep: bool = True) -> None:
        """Flush the recording; with a save path, rename it into place (keep) or delete it."""
        import os

        self.rr.disconnect()
        if self._tmp is not None:
            if keep:
                os.chmod(self._tmp, 0o644)
                os.replace(self._tmp, self.save_path)
            else:
                self._tmp.unlink(missing_ok=True)
            self._tmp = None
