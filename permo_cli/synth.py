"""``permo synth images`` and ``permo synth video``: labelled synthetic street data (layout:
:mod:`synth`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from core.errors import InputError
from core.log import get_logger
from permo_cli.common import add_verbosity_args
from permo_cli.report import emit

log = get_logger(__name__)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("synth", help="generate labelled synthetic street images or traffic clips",
                       description="Synthetic 2D/3D dense-mapping data (paper §5): RGB, instance/part/UV/depth "
                                   "maps, per-vehicle poses, shapes, boxes, keypoints; KITTI and ApolloCar3D exports.")
    s = p.add_subparsers(dest="synth_command", metavar="WHAT")
    s.required = True
    a = s.add_parser("images", help="labelled street images", description="Labelled street images, 1-25 vehicles "
                     "each; resumes in an existing --out made with the same options.")
    a.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    a.add_argument("--count", type=int, required=True, metavar="N", help="number of images")
    a.add_argument("--seed", type=int, default=0, metavar="S", help="seed of the first image (default 0)")
    a.add_argument("--camera", default="kitti", metavar="kitti|apollo|apollo-full|FILE",
                   help="camera preset or intrinsics file (JSON/YAML with size; default kitti 1242x375)")
    a.add_argument("--cad", metavar="DIR", help="also use CAD meshes from DIR, aligned to the template")
    a.add_argument("--min-vehicles", type=int, default=1, help="fewest vehicles per image (default 1)")
    a.add_argument("--max-vehicles", type=int, default=25, help="most vehicles per image (default 25)")
    a.add_argument("--workers", type=int, default=2, help="parallel processes (default 2)")
    a.add_argument("--preview", action="store_true", help="write preview/contact_sheet.png (RGB, parts, UV, depth)")
    a.add_argument("--json", action="store_true", help="print run statistics as JSON")
    add_verbosity_args(a)
    a.set_defaults(func=run_images)
    v = s.add_parser("video", help="a labelled traffic clip (mp4 + per-frame labels + KITTI tracking GT)",
                     description="A labelled traffic clip: video.mp4, per-frame labels and maps as for images, KITTI "
                                 "tracking ground truth, camera poses and every vehicle's trajectory; the same seed "
                                 "and options give the same files. Resumes in an existing --out made with the same "
                                 "options.")
    v.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    v.add_argument("--frames", type=int, required=True, metavar="N", help="number of frames")
    v.add_argument("--fps", type=float, default=10.0, metavar="F", help="frame rate of the clip and its labels (default 10)")
    v.add_argument("--seed", type=int, default=0, metavar="S", help="scene seed: layout, vehicles, lighting (default 0)")
    v.add_argument("--camera", default="kitti", metavar="kitti|apollo|apollo-full|FILE",
                   help="camera preset or intrinsics file (JSON/YAML with size; default kitti 1242x375)")
    v.add_argument("--ego-motion", action="store_true", help="the camera drives along its lane (default: it is parked)")
    v.add_argument("--heavy-share", type=float, default=0.0, metavar="P",
                   help="share of vehicles drawn from the truck and bus templates (default 0)")
    v.add_argument("--workers", type=int, default=2, help="parallel rendering processes (default 2)")
    v.add_argument("--preview", action="store_true", help="write preview/contact_sheet.png of a few frames")
    v.add_argument("--json", action="store_true", help="print run statistics as JSON")
    add_verbosity_args(v)
    v.set_defaults(func=run_video)


def load_cad_shapes(folder: str, model) -> list[tuple[str, str, object]]:
    """[(name, vehicle type, template-topology vertices)] for every CAD mesh in ``folder``."""
    from training.cad_folder import align_folder
    from training.cad_io import DEFAULT_FORWARD, DEFAULT_UP

    if not Path(folder).is_dir():
        raise InputError(f"--cad {folder} is not a folder")
    aligned = align_folder(folder, model.template, DEFAULT_UP, DEFAULT_FORWARD, "notchback")
    if not aligned.names:
        raise InputError(f"--cad {folder} holds no CAD meshes")
    return [(n, t, v.astype("float32")) for n, t, v in zip(aligned.names, aligned.types, aligned.vertices)]


def run_images(args: argparse.Namespace) -> int:
    from synth.dataset import GenConfig, camera_rig, default_model_factory, generate_dataset
    from synth.preview import contact_sheet

    if not 1 <= args.min_vehicles <= args.max_vehicles:
        raise InputError("need 1 <= --min-vehicles <= --max-vehicles")
    rig = camera_rig(args.camera)
    cad = None
    info = {"name": "perceive.vehicle_model default"}
    if args.cad:
        cad = load_cad_shapes(args.cad, default_model_factory())
    cfg = GenConfig(rig=rig, seed=args.seed, min_vehicles=args.min_vehicles, max_vehicles=args.max_vehicles)
    st = generate_dataset(args.out, args.count, cfg, workers=args.workers, cad=cad, model_info=info)
    if args.preview:
        st["preview"] = str(contact_sheet(args.out, list(range(min(args.count, 4)))))
    rate = st["made"] / st["wall_s"] if st["made"] and st["wall_s"] > 0 else None
    st["images_per_s"] = rate

    def text(report: dict, _args: argparse.Namespace) -> str:
        return (f"{args.out}: {report['made']} made, {report['skipped']} already complete"
                + (f", {rate:.2f} images/s" if rate else ""))

    # --out is the dataset's folder, not a report file: print only.
    emit({k: v for k, v in st.items() if k != "sample_s"}, args, text, out=None)
    return 0


def run_video(args: argparse.Namespace) -> int:
    from synth.dataset import camera_rig
    from synth.preview import contact_sheet
    from synth.video import VideoConfig, make_clip

    st = make_clip(args.out, VideoConfig(camera_rig(args.camera), args.seed, args.frames, args.fps, args.ego_motion,
                                         args.heavy_share), workers=args.workers)
    if args.preview:
        n = args.frames
        st["preview"] = str(contact_sheet(args.out, sorted({0, n // 3, (2 * n) // 3, n - 1})))
    # --out is the clip's folder, not a report file: print only.
    emit(st, args, lambda r, _args: f"{r['mp4']}: {r['frames']} frames, {r['tracks']} tracks", out=None)
    return 0
