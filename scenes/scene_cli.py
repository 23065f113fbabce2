"""``permo scene validate FILE...``: check written scenes and assets (USD, glTF, OpenSCENARIO, KITTI)."""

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
