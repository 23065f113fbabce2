"""Synthetic 2D/3D dense-mapping data (paper §5): labelled street images and traffic clips
(docs/design.md#synthetic-data).

Commands: ``permo synth images``, ``permo synth video``, ``permo bench synth``. Library entry points:
:func:`synth.sample.generate_sample` (one labelled image in memory),
:func:`synth.dataset.generate_dataset` (a folder, parallel and resumable),
:func:`synth.video.make_clip` / :func:`synth.video.make_demo_clip` (a clip).

Output layout ``permo-synth/1``
===============================

One folder per run; ``NNNNNN`` is the zero-padded sample (or frame) index::

    OUT/
      manifest.json              format "permo-synth/1", kind ("images" | "video"), seed, count or
                                 frames/fps/ego_motion, camera (fx fy cx cy width height height_m
                                 pitch_deg), vehicle-count range, model, CAD sources, part names
      image_2/NNNNNN.png         RGB, 8-bit sRGB (blur, noise and exposure applied; labels are not)
      instance/NNNNNN.png        uint16: 0 background, 1..N vehicle instance (= "instance_id")
      part/NNNNNN.png            uint8: 0 background, 1..18 = PART_NAMES index + 1 (19 classes)
      dense/NNNNNN.npz           uv (H, W, 2) float32 atlas UV of the visible vehicle surface, origin
                                 top-left, v down, in [0, 1]; NaN off vehicles. depth (H, W) float32
                                 camera z (metres) of the visible surface, vehicles and background;
                                 0 where there is no surface (sky)
      labels/NNNNNN.json         per image: camera, T_world_from_cam, scenario, road, environment,
                                 sensor effects, and "vehicles" (below); written last, so its presence
                                 marks a complete sample
      label_2/NNNNNN.txt         KITTI object labels (devkit format, one line per vehicle)
      calib/NNNNNN.txt           KITTI calib: P2 = [K | 0], R0_rect = I (the camera is camera 2)
      apollo/car_poses/NNNNNN.json  ApolloCar3D-style list: pose [roll, pitch, yaw, x, y, z]
                                 (R = Rz(yaw) Ry(pitch) Rx(roll), camera frame, origin at the 3D box
                                 centre, car axes x right / y down / z forward), area, visible_rate,
                                 "mesh" (path, relative to the JSON's folder) instead of a car_id
      apollo/car_models/NNNNNN_II.ply  that vehicle's mesh in the same car frame (binary PLY)
      preview/contact_sheet.png  with --preview: rows of RGB | parts | UV | depth
    video only:
      video.mp4                  H.264 (yuv420p); an odd image height/width is padded by one black
                                 row/column at the bottom/right
      tracking/label_02/0000.txt KITTI tracking ground truth (frame track_id type truncated(0/1/2)
                                 occluded alpha bbox h w l x y z ry); track_id = trajectories index
      tracking/calib/0000.txt    KITTI calib of the clip
      poses.txt                  per frame, T_world_from_cam as 12 numbers (3x4, row-major), KITTI
                                 odometry style
      trajectories.json          fps, T_world_from_cam per frame, per track: type, parked, shape
                                 coefficients, states [x, y, yaw, v] per frame (world, metres,
                                 radians, m/s), ego states
      labels/NNNNNN.json         also carry "frame", "time_s", "track_ids" (per vehicle, in order),
                                 "light_red"

Per-vehicle fields in ``labels/NNNNNN.json`` ("vehicles", ordered by instance_id): ``instance_id``,
``type`` (one of VEHICLE_TYPES), ``kitti_type`` (Car | Van), ``shape_coeffs`` (PCA coefficients, or
null for a CAD shape, then ``cad_source`` names it), ``T_cam_from_vehicle`` and
``T_world_from_vehicle`` (4x4), ``translation_cam``, ``quaternion_xyzw_cam``, ``dimensions_lwh``,
``box3d_vehicle_min/max`` (the mesh's box in the vehicle frame), ``box3d_corners_cam`` (8 x 3:
bottom face first), ``box2d_visible_xyxy`` (tight box of the instance pixels, inclusive pixel
indices), ``box2d_full_xyxy`` (box of the projected mesh, may extend past the image),
``visible_px``, ``full_px`` (silhouette area if nothing occluded it and the image were unbounded),
``in_image_px``, ``occlusion`` = 1 - visible_px / in_image_px, ``truncation`` = 1 - in_image_px /
full_px, ``kitti`` (the label_2 fields), ``apollo_pose``, ``keypoints`` (name, xyz_vehicle, xyz_cam,
uv, visible: projects onto its own instance at the right depth), ``role`` (lane, queue, parked,
crossing, turning; moving/parked in clips), ``speed_mps``, ``appearance`` (paint, finish, glass tint,
lights, tyres, dirt).

Frames and units follow :mod:`core.types` (camera OpenCV, world Z up, vehicle x forward / y left
/ z up with the origin at the bottom-face centre). KITTI ``location`` is the bottom centre of the
mesh's box; ``occluded`` is 0 (occlusion <= 0.1), 1 (<= 0.5) or 2; the 2D box is the full box clipped
to the image. Full-silhouette areas of vehicles whose box exceeds 256 px are measured at reduced
resolution (within about 1%).

Labels are exact: one OpenGL pass (OSMesa, no anti-aliasing) writes the id of the nearest triangle
per pixel; depth, UV, part and instance then come from intersecting the pixel-centre ray with that
triangle. A pixel belongs to a triangle when its centre is inside it (OpenGL's fixed-point coverage,
1/256 px). The same seed gives byte-identical files; sample i depends only on (seed, i, options).
"""

LAYOUT_VERSION = "permo-synth/1"


def generator_fingerprint() -> str:
    """8 hex digits of the sha256 of the synthetic generator's source (``synth`` and the
    rendering layer ``perceive/render``): the cache key of rendered clips, so that a changed renderer
    never serves clips of an older one."""
    import hashlib
    from pathlib import Path

    root = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for folder in (root, root.parent / "perceive" / "render"):
        for f in sorted(folder.glob("*.py")):
            h.update(f.name.encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:8]
