"""``permo eval texture``: texture quality (PSNR/SSIM per completion stage, novel-view re-renders)
and speed on synthetic data with known textures; single frame vs multi-frame on a clip."""

from __future__ import annotations

import argparse

from core.errors import InputError
from permo_cli.common import add_verbosity_args
from permo_cli.report import emit


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("texture", help="texture PSNR/SSIM per completion stage, novel views, speed (synthetic)",
                       description="Reconstruct textures with the ground-truth poses and shapes of a `permo synth "
                                   "images` folder and score them against the true atlases: PSNR and SSIM on the "
                                   "visible, part-, symmetric- and prior-completed texels, unlit re-renders from "
                                   "novel views, time per vehicle. With --video, also per track: best single frame "
                                   "against fusing up to --frames frames.")
    p.add_argument("--data", metavar="DIR", help="`permo synth images` output")
    p.add_argument("--video", metavar="CLIP",
                   help="`permo synth video` output (multi-frame fusion); with --holdout-views also a capture's "
                        "scene.permo.json (a real clip: its video and captured poses)")
    p.add_argument("--holdout-views", action="store_true",
                   help="with --video: per track, texture from every other view and score PSNR/SSIM of the "
                        "re-render in the held-out views, inside the vehicle's mask (and, on a synthetic clip, "
                        "the albedo PSNR of the same atlas)")
    p.add_argument("--fusion", action="append", default=[], metavar="OPTION=VALUE",
                   help="with --holdout-views: a field of the views' fusion (perceive.texture.fuse.FusionConfig), "
                        "e.g. deshade=true, specular_ratio=1.5, sharpness_power=1, joint_exposure=false; repeatable")
    p.add_argument("--relit", action="store_true",
                   help="with --holdout-views: light the atlas as each held-out frame is (its own shading "
                        "estimate, 3 light parameters) before scoring, the measure for an albedo without shading")
    p.add_argument("--frames", type=int, default=8, metavar="K", help="frames fused per track (default 8)")
    p.add_argument("--limit", type=int, metavar="N", help="use the first N images only")
    p.add_argument("--min-visible-px", type=int, default=500, metavar="P",
                   help="score vehicles with at least P visible pixels (default 500); all are timed")
    p.add_argument("--no-views", action="store_true", help="skip the novel-view re-renders")
    p.add_argument("--json", action="store_true", help="print JSON on stdout")
    add_verbosity_args(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from benchmarks.texture.evaluate import evaluate_images, evaluate_video, format_table
    from benchmarks.texture.holdout import format_holdout
    from perceive.vehicle_model import load_default_model

    if not args.data and not args.video:
        raise InputError("give --data DIR (synthetic images) and/or --video DIR (synthetic clip)")
    if args.frames < 1:
        raise InputError("--frames must be at least 1")
    if args.holdout_views and not args.video:
        raise InputError("--holdout-views needs --video CLIP")
    capture = bool(args.video) and args.video.endswith(".permo.json")
    if capture and not args.holdout_views:
        raise InputError(f"{args.video} is a capture file: give --holdout-views to score it")
    if args.holdout_views and args.frames < 2:
        raise InputError("--holdout-views needs --frames of at least 2 (one view to texture, one held out)")
    if (args.fusion or args.relit) and not args.holdout_views:
        raise InputError("--fusion and --relit need --holdout-views")
    fusion = fusion_config(args.fusion)
    model = load_default_model()
    out = {}
    if args.data:
        out["images"] = evaluate_images(args.data, model, args.limit, args.min_visible_px, views=not args.no_views)
    if args.video and args.holdout_views:
        out["holdout_views"] = _holdout(args, model, capture, fusion)
        if args.fusion:
            out["holdout_views"]["fusion"] = list(args.fusion)
        out["holdout_views"]["relit"] = bool(args.relit)
    elif args.video:
        out["video"] = evaluate_video(args.video, model, args.frames, args.min_visible_px)

    def text(_report, _args) -> None:
        for k, r in out.items():
            if k == "holdout_views":
                print(format_holdout(r))
                continue
            print(f"## {k}: {r['data']}")
            print(format_table(r))
            if k == "images":
                t = r["time_per_vehicle_s_all"]
                print(f"time per vehicle: median {t['median']:.3f} s wall, {t['cpu_median']:.3f} s CPU "
                      f"over {t['vehicles']} vehicles "
                      f"(one-off template setup {r['setup_s']:.2f} s)")

    emit(out, args, text)
    return 0


def fusion_config(options: list[str]):
    """The FusionConfig of ``--fusion OPTION=VALUE`` arguments (None without any); a bad name or value
    is an InputError."""
    import dataclasses
    import math

    from perceive.texture.fuse import FusionConfig

    if not options:
        return None
    fields = {f.name: f for f in dataclasses.fields(FusionConfig)}
    values = {}
    for opt in options:
        name, sep, raw = opt.partition("=")
        name = name.strip().replace("-", "_")
        if not sep or name not in fields:
            raise InputError(f"--fusion {opt!r}: expected OPTION=VALUE with OPTION one of {', '.join(fields)}")
        default = getattr(FusionConfig(), name)
        raw = raw.strip().lower()
        if isinstance(default, bool):
            if raw not in ("true", "false", "1", "0"):
                raise InputError(f"--fusion {opt!r}: {name} is true or false")
            values[name] = raw in ("true", "1")
            continue
        if raw == "none" and name in ("highlight_ratio", "specular_ratio"):
            values[name] = None
            continue
        try:
            v = float(raw)
        except ValueError:
            raise InputError(f"--fusion {opt!r}: {name} is a number") from None
        if not math.isfinite(v) or v < 0:
            raise InputError(f"--fusion {opt!r}: {name} must be a finite number >= 0")
        values[name] = v
    return FusionConfig(**values)


def _holdout(args: argparse.Namespace, model, capture: bool, fusion=None) -> dict:
    from benchmarks.texture.holdout import default_texture_fn

    fn = default_texture_fn(model.template, fusion=fusion) if fusion is not None else None
    if capture:
        from benchmarks.texture.holdout_capture import evaluate_capture_holdout

        return evaluate_capture_holdout(args.video, model, args.frames, texture_fn=fn, relit=args.relit)
    from benchmarks.texture.evaluate import evaluate_video_holdout

    return evaluate_video_holdout(args.video, model, args.frames, args.min_visible_px, texture_fn=fn,
                                  relit=args.relit)
