"""``permo scene validate FILE...`` (check written scenes and assets), ``permo scene convert``
(write other scene formats from a capture file or a USD scene, without perception) and
``permo scene edit`` (apply an edit file to a capture, then write scene formats), ``permo scene
render-over`` (the edited scene drawn over the original video) and ``permo scene fill-psnr``."""

from __future__ import annotations

import argparse

from permo_cli.common import add_verbosity_args

CAPTURE_HELP = ".permo.json capture file or .usd/.usda/.usdc scene"


def _add_scene_outputs(p: argparse.ArgumentParser) -> None:
    """The scene-writing options that `scene convert` and `scene edit` share, and verbosity."""
    p.add_argument("--out", action="append", required=True, metavar="SCENE",
                   help="output scene (.usd/.usda/.usdc, .glb, .xosc with its .xodr road, .xodr, .txt, or .permo.json); "
                        "may be given several times")
    p.add_argument("--assets-dir", metavar="DIR", help="where per-vehicle assets go (default: SCENE_assets/)")
    p.add_argument("--flatten", action="store_true", help="USD: write one flattened layer")
    p.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    add_verbosity_args(p)


def _add_edit_inputs(p: argparse.ArgumentParser) -> None:
    """The capture, its edit file and the overlap switch that `scene edit` and `scene render-over` share."""
    p.add_argument("input", metavar="CAPTURE", help=CAPTURE_HELP)
    p.add_argument("--edits", required=True, metavar="EDITS", help="edit file (.yaml/.yml or .json)")
    p.add_argument("--allow-overlap", action="store_true", help="keep edits whose vehicles overlap (warned)")


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("scene", help="work on a capture: validate, convert, preview, edit, render-over",
                       description="Work on a saved capture (scene.permo.json, or a USD scene permo-capture wrote) "
                                   "without running perception again: validate written files, convert to another "
                                   "format, preview it over its video, edit it, draw the edit over the video, "
                                   "measure the background fill.")
    ssub = p.add_subparsers(dest="scene_command", metavar="ACTION")
    ssub.required = True
    v = ssub.add_parser("validate", help="print validation errors of .usd/.usda/.usdc/.glb/.xosc/.xodr/.txt files",
                        description="USD: usd-core's UsdValidation with every validator; .glb: structure; "
                                    ".xosc, .xodr: the ASAM Quality Checker bundles (schema and rules, errors only); "
                                    ".txt: KITTI tracking lines. "
                                    "Exit status 1 if any file has errors.")
    v.add_argument("files", nargs="+", metavar="FILE")
    add_verbosity_args(v)
    v.set_defaults(func=run_validate)
    c = ssub.add_parser("convert", help="write scene formats from a .permo.json capture file (or a permo USD scene)",
                        description="Read a capture (SCENE.permo.json, written by permo-capture beside its first "
                                    "--out, or a USD scene it wrote) and write it again as any scene format, "
                                    "without running perception.")
    c.add_argument("input", metavar="CAPTURE", help=CAPTURE_HELP)
    _add_scene_outputs(c)
    c.set_defaults(func=run_convert)
    i = ssub.add_parser("info", help="list the tracks of a capture (ids, types, times) for an edit file",
                        description="Print one line per track of a capture (SCENE.permo.json or a permo USD scene): "
                                    "id, type, motion (static or moving), time span, frames with a state and with "
                                    "a detection, closest distance to the camera and length, i.e. what an edit "
                                    "file's track ids and selections refer to.")
    i.add_argument("input", metavar="CAPTURE", help=CAPTURE_HELP)
    i.add_argument("--json", action="store_true", help="print a JSON list instead of the table")
    add_verbosity_args(i)
    i.set_defaults(func=run_info)
    bp = ssub.add_parser("plot", help="bird's-eye view of a capture's trajectories (PNG)",
                         description="Draw a capture (SCENE.permo.json or a permo USD scene) from above: the "
                                     "camera's path, every track's trajectory on the ground with its footprint at "
                                     "its first and last state (static vehicles filled), a 10 m grid.")
    bp.add_argument("input", metavar="CAPTURE", help=CAPTURE_HELP)
    bp.add_argument("--out", required=True, metavar="PNG", help="output picture (.png)")
    bp.add_argument("--size", type=int, default=900, metavar="PX", help="longer side in pixels (default 900)")
    bp.add_argument("--overwrite", action="store_true", help="replace an existing output")
    add_verbosity_args(bp)
    bp.set_defaults(func=run_plot)
    pv = ssub.add_parser("preview", help="H.264 video of a capture against its source video",
                         description="Render a capture (SCENE.permo.json or a permo USD scene) from its captured "
                                     "camera beside each source frame, as permo-capture --preview does, without "
                                     "running perception.")
    pv.add_argument("input", metavar="CAPTURE", help=CAPTURE_HELP)
    pv.add_argument("--video", metavar="VIDEO", help="the source video or folder (default: the one the capture names)")
    pv.add_argument("--out", required=True, metavar="MP4", help="output video (.mp4)")
    pv.add_argument("--overwrite", action="store_true", help="replace an existing output")
    add_verbosity_args(pv)
    pv.set_defaults(func=run_preview)
    _add_edit_actions(ssub)


def _add_edit_actions(ssub: argparse._SubParsersAction) -> None:
    """`scene edit`, `scene render-over` and `scene fill-psnr`: the actions that change a capture."""
    e = ssub.add_parser("edit", help="remove, move, retime, swap, insert or mirror vehicles of a capture",
                        description="Apply an edit file (YAML or JSON list of {op: ..., fields}; see "
                                    "scenes/edit_file.py) to a capture in order, then write the edited scene. "
                                    "An edit that makes vehicles' 3D boxes intersect is refused (exit 2) "
                                    "unless --allow-overlap.")
    _add_edit_inputs(e)
    e.add_argument("--rerun", metavar="save:PATH", help="also write a rerun recording of the edited scene")
    _add_scene_outputs(e)
    e.set_defaults(func=run_edit)
    r = ssub.add_parser("render-over", help="draw an edited capture over its video (removed vehicles filled in)",
                        description="Removed and changed vehicles are filled from the background of neighbouring "
                                    "frames (through the camera motion), then OpenCV inpainting; edited and inserted "
                                    "vehicles are rendered over the frames with a contact shadow.")
    r.add_argument("video", metavar="VIDEO", help="the video (or image folder) the capture was made from")
    _add_edit_inputs(r)
    r.add_argument("--out", required=True, metavar="MP4", help="edited video (.mp4, H.264)")
    r.add_argument("--frames-dir", metavar="DIR", help="also write each edited frame as PNG")
    r.add_argument("--window", type=int, default=30, metavar="N", help="frames searched each side for background (default 30)")
    r.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    add_verbosity_args(r)
    r.set_defaults(func=run_render_over)
    m = ssub.add_parser("fill-psnr", help="measure render-over's background fill on a synthetic clip",
                        description="Render the synthetic clip (permo synth video) with and without one vehicle, "
                                    "remove it from the ground-truth scene with render-over's fill, and print the "
                                    "PSNR of the filled region against the true background.")
    m.add_argument("--seed", type=int, default=0, help="clip seed (default 0, the README's demo clip)")
    m.add_argument("--frames", type=int, default=40, help="clip length (default 40, the demo clip's)")
    m.add_argument("--fps", type=float, default=10.0)
    m.add_argument("--ego-motion", action="store_true", help="the camera drives along its lane")
    m.add_argument("--vehicle", type=int, metavar="ID", help="agent index + 1 to remove (default: the moving one "
                                                             "covering most pixels)")
    m.add_argument("--window", type=int, default=30, metavar="N", help="frames searched each side (default 30)")
    m.add_argument("--json", action="store_true")
    add_verbosity_args(m)
    m.set_defaults(func=run_fill_psnr)


def _rerun_file(args: argparse.Namespace) -> str | None:
    """The file of ``--rerun save:PATH`` (None without --rerun); InputError for another form."""
    from core.errors import InputError

    rerun = getattr(args, "rerun", None)
    if rerun is None:
        return None
    if not rerun.startswith("save:") or not rerun[5:]:
        raise InputError(f"--rerun {rerun}: use save:PATH")
    return rerun[5:]


def check_scene_io(args: argparse.Namespace) -> None:
    """Every output of `scene convert` / `scene edit` checked before the capture is read: none is an input
    (the capture, the edit file) or another output, by resolved path and inode; each is writable and
    replaces an existing file only with --overwrite."""
    from core.fsio import check_inputs_outputs, check_output_file
    from scenes.export import implied_roads

    rerun = _rerun_file(args)
    roads = implied_roads(args.out)  # the .xodr an .xosc writes beside it
    check_inputs_outputs([("CAPTURE", args.input), ("--edits", getattr(args, "edits", None))],
                         [*(("--out", o) for o in args.out), *(("the road of the .xosc", r) for r in roads),
                          ("--rerun save:", rerun)])
    for o in [*args.out, *roads, *([rerun] if rerun else [])]:
        check_output_file(o, overwrite=args.overwrite)


def run_validate(args: argparse.Namespace) -> int:
    from pathlib import Path

    from core.errors import InputError
    from scenes.validate import validate_file

    for f in args.files:  # a file that is not there is a mistyped argument: refused before any check
        if not Path(f).exists():
            raise InputError(f"{f}: no such file")
    bad = 0
    for f in args.files:
        try:
            errors = validate_file(f)
        except InputError as e:  # a missing file or one of another format is this file's verdict
            errors = [str(e)]
        print(f"{f}: {len(errors)} error(s)")
        for e in errors:
            print(f"  {e}")
        bad += bool(errors)
    return 1 if bad else 0


def run_info(args: argparse.Namespace) -> int:
    import dataclasses
    import json

    from scenes.capture_file import read_scene_file
    from scenes.edit import track_summaries

    scene = read_scene_file(args.input)
    rows = track_summaries(scene)
    if args.json:
        print(json.dumps([dataclasses.asdict(r) for r in rows], indent=1))
        return 0
    print(f"{args.input}: {len(rows)} tracks, {len(scene.frame_indices)} frames at {scene.fps:g} fps")
    lanes = scene.lanes
    print("lanes: none found (the road takes the default width)" if lanes is None else
          f"lanes: {lanes.width_m:.2f} m wide, {lanes.lanes_left} seen left and {lanes.lanes_right} right of the "
          f"camera's lane, lines in {lanes.frames_with_lines} of {lanes.frames} frames, confidence {lanes.confidence:.2f}")
    print(f"{'track':>5}  {'type':10} {'motion':7} {'from_s':>6} {'to_s':>6} {'frames':>6} {'seen':>5} "
          f"{'closest_m':>9} {'length_m':>8}")
    for r in rows:
        print(f"{r.track_id:>5}  {r.vehicle_type:10} {r.motion:7} {r.from_s:6.1f} {r.to_s:6.1f} {r.frames:6d} "
              f"{r.observed:5d} {r.closest_m:9.1f} {r.length_m:8.2f}")
    return 0


def run_plot(args: argparse.Namespace) -> int:
    from pathlib import Path

    from core.errors import InputError
    from core.fsio import check_inputs_outputs, check_output_file
    from scenes.bev_plot import write_bev_plot
    from scenes.capture_file import read_scene_file

    if Path(args.out).suffix.lower() != ".png":
        raise InputError(f"--out {args.out}: the plot is a PNG; give a .png path")
    if not 200 <= args.size <= 8000:
        raise InputError(f"--size must be between 200 and 8000 pixels, got {args.size}")
    check_inputs_outputs({"CAPTURE": args.input}, {"--out": args.out})
    check_output_file(args.out, overwrite=args.overwrite)
    scene = read_scene_file(args.input)
    write_bev_plot(args.out, scene, args.size)
    print(f"{args.input}: {len(scene.tracks)} tracks -> {args.out}")
    return 0


def scene_claims(args: argparse.Namespace) -> list:
    """Every file and folder `scene convert` / `scene edit` writes (scene files, capture files, their assets
    folders, the rerun recording), for :func:`core.fsio.claim_outputs`: a second run on one of them is
    refused while the first writes, so two runs never mix their files."""
    from pathlib import Path

    from scenes.capture_file import capture_assets_dir, is_capture_file
    from scenes.export import assets_dirs

    scenes_out = [o for o in args.out if not is_capture_file(o)]
    dirs = assets_dirs(scenes_out, args.assets_dir) | {Path(args.assets_dir) if args.assets_dir else
                                                       capture_assets_dir(o) for o in args.out if is_capture_file(o)}
    rerun = getattr(args, "rerun", None)
    return [*args.out, *sorted(dirs), *([rerun[5:]] if rerun and rerun.startswith("save:") else [])]


def run_convert(args: argparse.Namespace) -> int:
    from core.fsio import claim_outputs

    with claim_outputs(scene_claims(args)):
        return _convert(args)


def _convert(args: argparse.Namespace) -> int:
    from pathlib import Path

    from scenes.capture_file import (
        capture_assets_dir,
        is_capture_file,
        read_scene_file,
        read_source_check,
        source_assets_dir,
        write_capture_file,
    )
    from scenes.export import assets_dirs, export_asset_paths, export_scenes

    check_scene_io(args)  # before the scene is read or anything is written
    captures = [o for o in args.out if is_capture_file(o)]
    scenes_out = [o for o in args.out if not is_capture_file(o)]
    scene = read_scene_file(args.input)
    src_assets = source_assets_dir(args.input)
    written = (export_scenes(scene, scenes_out, args.assets_dir, overwrite=args.overwrite, flatten=args.flatten,
                             existing_assets=src_assets) if scenes_out else [])
    shared = assets_dirs(scenes_out, args.assets_dir)
    source_check = read_source_check(args.input) if captures else None
    for o in captures:
        adir = Path(args.assets_dir) if args.assets_dir else capture_assets_dir(o)
        there = adir in shared or (src_assets is not None and adir.resolve() == src_assets.resolve()
                                   and all(p.is_file() for p in export_asset_paths(scene, adir)))
        written += write_capture_file(o, scene, adir, overwrite=args.overwrite, write_assets=not there,
                                      source_check=source_check)
    print(f"{args.input}: {len(scene.tracks)} tracks, {len(scene.frame_indices)} frames -> "
          f"{', '.join(args.out)} ({len(written)} files)")
    return 0


def run_edit(args: argparse.Namespace) -> int:
    from core.fsio import claim_outputs

    with claim_outputs(scene_claims(args)):
        return _edit(args)


def _edit(args: argparse.Namespace) -> int:
    from pathlib import Path

    from scenes.capture_file import (
        capture_assets_dir,
        is_capture_file,
        read_scene_file,
        read_source_check,
        write_capture_file,
    )
    from scenes.edit import apply_edits, track_ids
    from scenes.edit_file import load_edits
    from scenes.export import assets_dirs, export_scenes

    check_scene_io(args)  # the outputs and the edit file are checked before the scene is read
    edits = load_edits(args.edits)
    scene = read_scene_file(args.input)
    ed = apply_edits(scene, edits, allow_overlap=args.allow_overlap)
    captures = [o for o in args.out if is_capture_file(o)]
    scenes_out = [o for o in args.out if not is_capture_file(o)]
    # Fresh assets always: a swapped or inserted vehicle reuses a track_N file name with other content.
    written = (export_scenes(ed.scene, scenes_out, args.assets_dir, overwrite=args.overwrite, flatten=args.flatten)
               if scenes_out else [])
    shared = assets_dirs(scenes_out, args.assets_dir)
    source_check = read_source_check(args.input) if captures else None
    for o in captures:
        adir = Path(args.assets_dir) if args.assets_dir else capture_assets_dir(o)
        written += write_capture_file(o, ed.scene, adir, overwrite=args.overwrite, write_assets=adir not in shared,
                                      source_check=source_check)
    if args.rerun is not None:
        from scenes.viz_rerun import RerunLogger

        rec = RerunLogger(args.rerun, app_id="permo-scene-edit")
        rec.log_scene(ed.scene)
        rec.close()
    print(f"{args.input}: {len(edits)} edit(s), tracks {track_ids(scene)} -> {track_ids(ed.scene)}"
          + (f", {len(ed.overlaps)} overlap(s) allowed" if ed.overlaps else "")
          + f" -> {', '.join(args.out)} ({len(written)} files)")
    return 0


def run_render_over(args: argparse.Namespace) -> int:
    from core.errors import InputError
    from scenes.render_over import FillConfig, render_over_video

    if args.window < 0:
        raise InputError(f"--window must be >= 0, got {args.window}")
    res = render_over_video(args.video, args.input, args.edits, args.out, allow_overlap=args.allow_overlap,
                            overwrite=args.overwrite, cfg=FillConfig(window=args.window), frames_dir=args.frames_dir)
    share = 1 - res["inpainted_px"] / max(res["filled_px"], 1)
    print(f"{args.out}: {res['frames']} frames, tracks {res['tracks_before']} -> {res['tracks_after']}; "
          f"{res['filled_px']} px filled ({100 * share:.1f}% from neighbouring frames)")
    return 0


def run_fill_psnr(args: argparse.Namespace) -> int:
    from core.errors import InputError
    from permo_cli.report import emit
    from scenes.render_over import FillConfig, measure_fill

    if args.frames < 2 or args.window < 0:
        raise InputError("--frames must be at least 2 and --window at least 0")
    m = measure_fill(seed=args.seed, frames=args.frames, fps=args.fps, ego_motion=args.ego_motion,
                     vehicle=args.vehicle, cfg=FillConfig(window=args.window))

    def text(_report: dict, _args: argparse.Namespace) -> str:
        return (f"clip seed {args.seed}, {args.frames} frames{' (ego-motion)' if args.ego_motion else ''}: vehicle "
                f"{m.vehicle} removed in {m.frames} frames, {m.region_px} px filled "
                f"({100 * m.from_neighbours:.1f}% from neighbouring frames)\n"
                f"PSNR of the filled region: {m.psnr_db:.2f} dB (inpainting only {m.psnr_inpaint_only_db:.2f} dB, "
                f"unedited {m.psnr_unedited_db:.2f} dB); over the vehicle's own pixels {m.psnr_vehicle_px_db:.2f} dB")

    emit(m.to_json(), args, text, indent=None)
    return 0


def run_preview(args: argparse.Namespace) -> int:
    from pathlib import Path

    from core.errors import InputError
    from core.frames import FrameReader, check_source, iter_frames
    from core.fsio import check_inputs_outputs
    from scenes.capture_file import read_scene_file, read_source_check
    from scenes.preview import check_preview_path, write_preview

    check_inputs_outputs({"CAPTURE": args.input, "--video": args.video}, {"--out": args.out})
    check_preview_path(args.out, overwrite=args.overwrite)
    scene = read_scene_file(args.input)
    video = args.video or scene.source
    if not video or not Path(video).exists():
        raise InputError(f"{args.input}: its source video {video!r} is not there; pass --video")
    reader = FrameReader(video, 0, 1, int(scene.frame_indices[-1]) + 1)
    if (reader.info.width, reader.info.height) != scene.camera.size:
        raise InputError(f"{video} is {reader.info.width}x{reader.info.height}, the capture's camera "
                         f"{scene.camera.width}x{scene.camera.height}: not its source video")
    check_source(video, int(scene.frame_indices[-1]), read_source_check(args.input), "the capture")
    write_preview(args.out, scene, iter_frames(reader, scene.camera), overwrite=args.overwrite)
    print(f"{args.input}: {len(scene.frame_indices)} frames -> {args.out}")
    return 0
