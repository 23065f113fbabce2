"""``permo scene validate FILE...`` (check written scenes and assets), ``permo scene convert``
(write other scene formats from a capture file or a USD scene, without perception) and
``permo scene edit`` (apply an edit file to a capture, then write scene formats)."""

from __future__ import annotations

import argparse

from perceive.cli_common import add_verbosity_args


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("scene", help="check exported scenes and assets",
                       description="Tools for exported traffic scenes.")
    ssub = p.add_subparsers(dest="scene_command", metavar="ACTION")
    ssub.required = True
    v = ssub.add_parser("validate", help="print validation errors of .usd/.usda/.usdc/.glb/.xosc/.txt files",
                        description="USD: usd-core's UsdValidation with every validator; .glb: structure; "
                                    ".xosc: the ASAM OpenSCENARIO 1.0 schema; .txt: KITTI tracking lines. "
                                    "Exit status 1 if any file has errors.")
    v.add_argument("files", nargs="+", metavar="FILE")
    add_verbosity_args(v)
    v.set_defaults(func=run_validate)
    c = ssub.add_parser("convert", help="write scene formats from a .permo.json capture file (or a permo USD scene)",
                        description="Read a capture (SCENE.permo.json, written by permo-capture beside its first "
                                    "--out, or a USD scene it wrote) and write it again as any scene format, "
                                    "without running perception.")
    c.add_argument("input", metavar="CAPTURE", help=".permo.json capture file or .usd/.usda/.usdc scene")
    c.add_argument("--out", action="append", required=True, metavar="SCENE",
                   help="output scene (.usd/.usda/.usdc, .glb, .xosc, .txt, or .permo.json); may be given several times")
    c.add_argument("--assets-dir", metavar="DIR", help="where per-vehicle assets go (default: SCENE_assets/)")
    c.add_argument("--flatten", action="store_true", help="USD: write one flattened layer")
    c.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    add_verbosity_args(c)
    c.set_defaults(func=run_convert)
    e = ssub.add_parser("edit", help="remove, move, retime, swap, insert or mirror vehicles of a capture",
                        description="Apply an edit file (YAML or JSON list of {op: ..., fields}; see "
                                    "scenes/edit_file.py) to a capture in order, then write the edited scene. "
                                    "An edit that makes vehicles' 3D boxes intersect is refused (exit 2) "
                                    "unless --allow-overlap.")
    e.add_argument("input", metavar="CAPTURE", help=".permo.json capture file or .usd/.usda/.usdc scene")
    e.add_argument("--edits", required=True, metavar="EDITS", help="edit file (.yaml/.yml or .json)")
    e.add_argument("--out", action="append", required=True, metavar="SCENE",
                   help="output scene (.usd/.usda/.usdc, .glb, .xosc, .txt, or .permo.json); may be given several times")
    e.add_argument("--allow-overlap", action="store_true", help="keep edits whose vehicles overlap (warned)")
    e.add_argument("--rerun", metavar="save:PATH", help="also write a rerun recording of the edited scene")
    e.add_argument("--assets-dir", metavar="DIR", help="where per-vehicle assets go (default: SCENE_assets/)")
    e.add_argument("--flatten", action="store_true", help="USD: write one flattened layer")
    e.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    add_verbosity_args(e)
    e.set_defaults(func=run_edit)


def run_validate(args: argparse.Namespace) -> int:
    from scenes.validate import validate_file

    bad = 0
    for f in args.files:
        errors = validate_file(f)
        print(f"{f}: {len(errors)} error(s)")
        for e in errors:
            print(f"  {e}")
        bad += bool(errors)
    return 1 if bad else 0


def run_convert(args: argparse.Namespace) -> int:
    from pathlib import Path

    from perceive.errors import InputError
    from perceive.fsio import check_output_file
    from scenes.capture_file import read_scene_file
    from scenes.export import assets_dirs, export_asset_paths, export_scenes

    src = Path(args.input).resolve()
    for o in args.out:
        if Path(o).resolve() == src:
            raise InputError(f"--out {o} is the input; choose another path")
    from scenes.capture_file import capture_assets_dir, is_capture_file, source_assets_dir, write_capture_file

    captures = [o for o in args.out if is_capture_file(o)]
    scenes_out = [o for o in args.out if not is_capture_file(o)]
    for o in captures:  # checked before the scene is read or anything is written
        check_output_file(o, overwrite=args.overwrite)
    scene = read_scene_file(args.input)
    src_assets = source_assets_dir(args.input)
    written = (export_scenes(scene, scenes_out, args.assets_dir, overwrite=args.overwrite, flatten=args.flatten,
                             existing_assets=src_assets) if scenes_out else [])
    shared = assets_dirs(scenes_out, args.assets_dir)
    for o in captures:
        adir = Path(args.assets_dir) if args.assets_dir else capture_assets_dir(o)
        there = adir in shared or (src_assets is not None and adir.resolve() == src_assets.resolve()
                                   and all(p.is_file() for p in export_asset_paths(scene, adir)))
        written += write_capture_file(o, scene, adir, overwrite=args.overwrite, write_assets=not there)
    print(f"{args.input}: {len(scene.tracks)} tracks, {len(scene.frame_indices)} frames -> "
          f"{', '.join(args.out)} ({len(written)} files)")
    return 0


def run_edit(args: argparse.Namespace) -> int:
    from pathlib import Path

    from perceive.errors import InputError
    from perceive.fsio import check_output_file
    from scenes.capture_file import capture_assets_dir, is_capture_file, read_scene_file, write_capture_file
    from scenes.edit import apply_edits, track_ids
    from scenes.edit_file import load_edits
    from scenes.export import assets_dirs, export_scenes

    edits = load_edits(args.edits)  # the edit file and every output are checked before the scene is read
    src = Path(args.input).resolve()
    for o in args.out:
        if Path(o).resolve() == src:
            raise InputError(f"--out {o} is the input; choose another path")
        check_output_file(o, overwrite=args.overwrite)
    if args.rerun is not None and not args.rerun.startswith("save:"):
        raise InputError(f"--rerun {args.rerun}: use save:PATH")
    scene = read_scene_file(args.input)
    ed = apply_edits(scene, edits, allow_overlap=args.allow_overlap)
    captures = [o for o in args.out if is_capture_file(o)]
    scenes_out = [o for o in args.out if not is_capture_file(o)]
    # Fresh assets always: a swapped or inserted vehicle reuses a track_N file name with other content.
    written = (export_scenes(ed.scene, scenes_out, args.assets_dir, overwrite=args.overwrite, flatten=args.flatten)
               if scenes_out else [])
    shared = assets_dirs(scenes_out, args.assets_dir)
    for o in captures:
        adir = Path(args.assets_dir) if args.assets_dir else capture_assets_dir(o)
        written += write_capture_file(o, ed.scene, adir, overwrite=args.overwrite, write_assets=adir not in shared)
    if args.rerun is not None:
        from scenes.viz_rerun import RerunLogger

        rec = RerunLogger(args.rerun, app_id="permo-scene-edit")
        rec.log_scene(ed.scene)
        rec.close()
    print(f"{args.input}: {len(edits)} edit(s), tracks {track_ids(scene)} -> {track_ids(ed.scene)}"
          + (f", {len(ed.overlaps)} overlap(s) allowed" if ed.overlaps else "")
          + f" -> {', '.join(args.out)} ({len(written)} files)")
    return 0
