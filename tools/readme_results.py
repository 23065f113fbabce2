"""Regenerate the numbers of README.md's Results section by running its commands.

    .venv/bin/python tools/readme_results.py --list              # sections, with their rough cost
    .venv/bin/python tools/readme_results.py --only demo,kitti   # a subset (the whole set takes hours)
    .venv/bin/python tools/readme_results.py --all --work runs/results

Each section runs the README's commands as written there (``permo`` and ``permo-capture`` of this
venv, in a scratch folder; ``--work DIR`` keeps it), prints each command's own table or JSON, and for
the capture runs also prints the README table row built from report.json. Sections that need the
third-party data of ../shared/testdata (``PERMO_TESTDATA`` elsewhere) are skipped, saying so, where it
is absent. Timings depend on the machine and its load: the script prints ``uptime`` before each
section.

Every table of the Results section is either named by a section (:attr:`Section.tables`) or listed,
with the reason, in :data:`NOT_REGENERATED`; tests/tools/test_readme_results.py checks both that and
that every command here is accepted by the command-line parsers. Where the README says a table was
measured with the earlier ``dense_v3.pt`` weights, the command passes them, so it regenerates that
table as it stands.

tests/scenes/test_readme_demo.py uses :func:`readme_demo_row` and :func:`demo_row` to check the
quick-start demo's figures against the README.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent

DEMO = "permo-capture --demo --out scene.usd --flatten --report report.json --rerun save:scene.rrd --overwrite"
DASHCAM = ("permo-capture $T/dashcam_udacity/test_video.mp4 --intrinsics $T/dashcam_udacity/camera_intrinsics.json "
           "--out dash.usd --flatten --report dash.json --rerun save:dash.rrd --overwrite")
VAL = "[ -f VAL/manifest.json ] || permo synth images --out VAL --count 100 --seed 200"
CLIP = "[ -f CLIP/manifest.json ] || permo synth video --out CLIP --frames 30 --fps 5 --seed 3 --ego-motion"
DATA300 = "[ -f DATA/manifest.json ] || permo synth images --out DATA --count 300 --seed 100"
# The README does not name the training set of train-position; seed 100 as the ablation's training set.
DATA600 = "[ -f DATA600/manifest.json ] || permo synth images --out DATA600 --count 600 --seed 100"
V3 = "--weights $ROOT/perceive/data/dense_v3.pt"
# dense_v4 with its own position regressor: the README tables measured with it, and its column of the dense table.
V4 = "--weights $ROOT/perceive/data/dense_v4.pt --position-weights $ROOT/perceive/data/position_v2.pt"
CARPARTS = "$T/car_parts/trainingset/annotations.json"
REAL_PARTS = f"permo eval real-parts --annotations {CARPARTS} --split $ROOT/perceive/data/car_parts_split.json"
CITYSCAPES = ("C=$T/cityscapes_sample; permo eval real-masks "
              "$C/leftImg8bit/val/frankfurt/frankfurt_000000_000294_leftImg8bit.png "
              "--instances $C/gtFine/val/frankfurt/frankfurt_000000_000294_gtFine_instanceIds.png")
KITTI_PERCEIVE = ("mkdir -p pred/label_2 && for f in $K/image_2/*.png; do s=$(basename $f .png); "
                  "permo perceive $f --intrinsics $K/calib/$s.txt --out pred/$s.json --kitti pred/label_2/$s.txt "
                  "--viz pred/$s.png -q --overwrite; done")
KITTI_POSE = "permo eval pose --pred pred/label_2 --gt $K/label_2 --format kitti --kitti-sampling interp --per-object"
KITTI_TRACK = ("permo eval track --kitti-detections $T/kitti_tracking_val/detections_pointrcnn_car "
               "--labels $T/kitti_tracking_val/label_02 --seqmap $T/kitti_tracking_val/evaluate_tracking.seqmap.val")


@dataclass(frozen=True)
class Section:
    """One part of the README's Results section: its commands and the tables they regenerate."""

    name: str
    """Short name for --only."""
    heading: str
    """The README heading (or bold paragraph) it regenerates."""
    minutes: float
    """Rough cost on the 2-core development machine, minutes."""
    testdata: bool
    """Needs ../shared/testdata."""
    commands: tuple[str, ...]
    """Shell lines, as in the README; $K is the KITTI object folder, $T the testdata folder, $ROOT the
    checkout."""
    tables: tuple[str, ...] = ()
    """The README tables it regenerates, each named by the first two cells of its header row
    (:func:`table_key`); tests/tools/test_readme_results.py checks that every table of the Results
    section is named by a section here or in NOT_REGENERATED."""
    report: str | None = None
    """A capture report.json (relative to the work folder) to print as a README row."""


SECTIONS: tuple[Section, ...] = (
    Section("model", "Vehicle model", 1, False,
            ("permo template info",
             "permo template build-basis --out vehicle_model_v1.npz --seed 0"), tables=(" | value",)),
    Section("cad", "Template-to-CAD alignment", 20, True,
            (("permo basis build --cad $T/apollocar3d_models --out basis_all.npz --report build_report.json "
             "--cache aligned.npz"),
             "permo basis eval  --cad $T/apollocar3d_models --leave-out 6 --cache aligned.npz"),
            tables=("measure (mean over meshes of the per-mesh value) | mean",)),
    Section("synth", "Synthetic data", 2, False, ("permo bench synth --count 20 --repeats 3",)),
    Section("realism", "Synthetic realism", 10, True,
            ("[ -d /tmp/permo-46630b0 ] || git -C $ROOT worktree add --detach /tmp/permo-46630b0 46630b0",
             "[ -f REALISM_BEFORE/manifest.json ] || PYTHONPATH=/tmp/permo-46630b0 permo synth images --out REALISM_BEFORE --count 100 --seed 300",
             "[ -f REALISM_AFTER/manifest.json ] || permo synth images --out REALISM_AFTER --count 100 --seed 300",
             "permo eval detect --images REALISM_BEFORE/image_2 --labels REALISM_BEFORE/label_2 --json",
             "permo eval detect --images REALISM_AFTER/image_2 --labels REALISM_AFTER/label_2 --json",
             "permo eval detect --images $K/image_2 --labels $K/label_2 --json"),
            tables=("data (SSD `permo eval detect`) | easy",)),
    Section("detect", "Detection", 3, True,
            tuple(f"permo eval detect --images $K/image_2 --labels $K/label_2 --preset {p} --repeats 3"
                  for p in ("default", "fast", "tiled")), tables=("preset | easy",)),
    # The README measured the tight boxes with dense_v3.pt (the masks give the tight boxes).
    Section("tight-boxes", "Detection: tight boxes", 2, True,
            tuple(f"permo eval detect --images $K/image_2 --labels $K/label_2 --iou {iou}{tight} {V3}"
                  for iou in ("0.5", "0.7") for tight in ("", " --tight-boxes")), tables=("Car recall | easy",)),
    # v5 (shipped) column; the v3 and v4 columns are the same commands with their weights (the real-photo
    # rows of v3 and v4 were measured before and are not rerun here). The KITTI rows of that table come
    # from the "kitti" section, the initial-position row from "position".
    Section("dense", "Dense network", 30, True,
            (VAL, "permo eval dense --data VAL --max-images 100", f"permo eval dense --data VAL --max-images 100 {V4}",
             f"permo eval dense --data VAL --max-images 100 {V3}",
             REAL_PARTS, f"{REAL_PARTS} --boxes detector", f"{REAL_PARTS} {V3}",
             CITYSCAPES, f"{CITYSCAPES} {V3}",
             KITTI_PERCEIVE.replace("-q --overwrite", f"-q --overwrite {V3}"), KITTI_POSE),
            tables=("metric | v3 (scratch, synthetic only, 40 epochs)",)),
    Section("real-masks", "Dense network: real photos", 1, True, (CITYSCAPES + " --viz cs.png",)),
    Section("position", "Dense network: initial position, learned against geometric", 60, False,
            (VAL, DATA600,
             "permo train-position --data DATA600 --val VAL --max-images 600 --epochs 300 --seed 0 --out position_run")),
    # Rows 1-4 and the "old renders" rows were trained and validated on renders of the renderer before
    # the realism work (commit 46630b0), made from a worktree of that commit; the realism row on the
    # renderer of commit 527f206 (later renderer changes make other pixels).
    Section("train-ablation", "Dense network: ablation at a matched budget", 600, True,
            (*(f"[ -d /tmp/permo-{c} ] || git -C $ROOT worktree add --detach /tmp/permo-{c} {c}" for c in ("46630b0", "527f206")),
             *(f"[ -f {d}/manifest.json ] || PYTHONPATH=/tmp/permo-{c} permo synth images --out {d} --count {n} --seed {seed}"
               for c, tag in (("46630b0", "OLD"), ("527f206", "REAL")) for d, n, seed in ((f"DATA_{tag}", 300, 100), (f"VAL_{tag}", 100, 200))),
             *(f"permo train --data DATA_OLD --val VAL_OLD --max-images 300 --epochs 2 --lr-step-epochs 2 --optimizer adamw "
               f"--lr 0.001 --preset {preset} --real-parts {CARPARTS} --real-per-step {k} --out ablation_{preset}_{k}"
               for preset in ("default", "lite0", "ssd-mbv2") for k in ((0, 8) if preset != "ssd-mbv2" else (8,))),
             (f"permo train --data DATA_REAL --val VAL_REAL --max-images 300 --epochs 2 --lr-step-epochs 2 --optimizer adamw "
              f"--lr 0.001 --preset lite0 --real-parts {CARPARTS} --real-per-step 8 --out ablation_lite0_8_realism"),
             *(f"{REAL_PARTS} --weights {r}/model.pt && {CITYSCAPES} --weights {r}/model.pt && "
               f"{KITTI_PERCEIVE.replace('-q --overwrite', f'-q --overwrite --weights {r}/model.pt')} && {KITTI_POSE}"
               for r in ("ablation_default_0", "ablation_default_8", "ablation_lite0_0", "ablation_lite0_8",
                         "ablation_ssd-mbv2_8", "ablation_lite0_8_realism")),
             *(f"permo eval dense --data {v} --max-images 100 --weights {r}/model.pt"
               for r in ("ablation_lite0_8", "ablation_lite0_8_realism") for v in ("VAL_OLD", "VAL_REAL"))),
            tables=("encoder, supervision, renders | synthetic val: part mIoU / mask IoU / type (crops)",
                    "trained on | old-renderer val: mask AP50 / mAP, part mIoU, type")),
    Section("fit", "Pose and shape: the paper's ablation", 15, False,
            (VAL,
             "permo eval fit --data VAL --dense gt --presets A,A+B,A+B+C,lm --max-images 15",
             f"permo eval fit --data VAL --dense net --presets A,A+B,A+B+C,lm --max-images 15 {V3}",
             "permo bench fit --repeats 5",
             "permo bench perceive --vehicles 10 --repeats 5"), tables=("inputs | method",)),
    Section("fit-joint", "Pose and shape: least squares against the joint optimisation with Es", 30, False,
            (VAL, *(f"permo eval fit --data VAL --dense {d} --presets lm,joint --max-images 4" for d in ("net", "gt"))),
            tables=("inputs | lm: A3DP-Abs / c-l / c-s",)),
    Section("fit-ablation", "Pose and shape: the fitting changes of issue 14, step by step, on held-out synthetic data",
            15, False, (VAL, "permo eval fit --data VAL --ablation"), tables=("step | A3DP-Abs",)),
    Section("kitti", "Real KITTI frames", 2, True, (KITTI_PERCEIVE, KITTI_POSE), tables=("IoU | difficulty",)),
    Section("kitti-ablation", "Real KITTI frames: the fitting changes of issue 14, step by step", 5, True,
            ("permo eval pose --ablation $K --kitti-sampling interp",
             "permo eval pose --ablation $K --kitti-sampling interp --ground planes"),
            tables=("step | AP3D@0.5",)),
    Section("perceive-folder", "permo perceive on a folder: start-up and per-frame cost", 8, True,
            ("permo bench perceive-folder --images $K/image_2 --intrinsics $K/calib --repeats 5",),
            tables=("run | CPU, 1 frame", "run | start-up, CPU-s")),
    Section("texture", "Texture", 10, False,
            ("[ -f TEX/manifest.json ] || permo synth images --out TEX --count 20 --seed 7",
             "permo eval texture --data TEX", CLIP, "permo eval texture --video CLIP --frames 8"),
            tables=("region / view | PSNR (dB)",)),
    Section("track", "Tracking", 2, False,
            ("permo eval track --synthetic", "permo eval track --synthetic --ego-speed 8")),
    Section("track-kitti", "Tracking: peer benchmark, KITTI tracking val on PointRCNN detections", 3, True,
            (KITTI_TRACK, f"{KITTI_TRACK} --preset default"), tables=("tracker | HOTA",)),
    Section("capture-eval", "Tracking: through the whole capture", 50, False,
            (*(f"permo eval capture --synthetic --frames 60 --seed {s}{' --ego-motion' if drive else ''} "
               f"--detector {d} --camera-motion {'estimate' if drive else 'static'} "
               f"--out capture_{s}_{'driving' if drive else 'static'}_{d}.json"
               for d in ("gt", "ssd-mobilenet") for s in (0, 1) for drive in (False, True)),
             "permo eval capture --synthetic --frames 60 --seed 1",
             "permo eval capture --synthetic --frames 60 --seed 0 --ego-motion"),
            tables=("clip (60 frames) | detector",)),
    Section("ego", "Tracking: ego-motion", 3, False, (CLIP, "permo eval ego --clip CLIP")),
    Section("fill", "Scene editing: background fill", 17, False,
            ("permo scene fill-psnr --seed 0 --frames 40", "permo scene fill-psnr --seed 0 --frames 40 --ego-motion"),
            tables=("clip | removed",)),
    Section("demo", "Capture end to end: demo", 2, False, (DEMO,), tables=("clip | frames",), report="report.json"),
    Section("dashcam", "Capture end to end: Udacity dashcam", 2, True, (DASHCAM,), tables=("clip | frames",),
            report="dash.json"),
    Section("quality", "Capture end to end: label-free quality figures", 6, True,
            (("mkdir -p q_demo && cd q_demo && permo-capture --demo --out scene.usd --out scene.glb --out scene.xosc "
              "--out tracks.txt --preview preview.mp4 --report report.json --overwrite"),
             ("mkdir -p q_dash && cd q_dash && permo-capture $T/dashcam_udacity/test_video.mp4 --intrinsics "
              "$T/dashcam_udacity/camera_intrinsics.json --max-frames 40 --out scene.usd --preview preview.mp4 "
              "--report report.json --overwrite"),
             "permo eval capture --synthetic --frames 40 --seed 0 --json"),
            tables=("clip | command",)),
    Section("bench-capture", "Capture end to end: benchmark", 30, False,
            tuple(f"permo bench capture --frames 20 --repeat 3{extra} --memory-frames 100,1000"
                  for extra in ("", " --detector gt", " --texture")), tables=("detector | vehicles",)),
)

NOT_REGENERATED: dict[str, str] = {
}
"""README Results tables (named as in :attr:`Section.tables`) that no command regenerates, and why."""


def table_key(header_row: str) -> str:
    """A README table's name: the first two cells of its header row, e.g. ``"preset | easy"``."""
    cells = [c.strip() for c in header_row.strip().strip("|").split("|")]
    return " | ".join(cells[:2])


def results_tables(readme: str) -> list[str]:
    """:func:`table_key` of every table in the README's Results section, in order."""
    lines = readme.splitlines()
    try:
        start = next(i for i, line in enumerate(lines) if line.strip() == "## Results")
    except StopIteration:
        raise ValueError("README has no '## Results' section") from None
    end = next((i for i in range(start + 1, len(lines)) if lines[i].startswith("## ")), len(lines))
    sep = re.compile(r"^\|(\s*:?-{3,}:?\s*\|)+\s*$")
    return [table_key(lines[i - 1]) for i in range(start + 1, end) if sep.match(lines[i]) and lines[i - 1].startswith("|")]


# ------------------------------------------------------------------------------------------------
# The capture table rows (shared with tests/scenes/test_readme_demo.py)
# ------------------------------------------------------------------------------------------------

STAGES = ("detect", "dense", "fit", "texture", "ego", "track")


def _pitch(deg: float, std: float | None) -> str:
    spread = "" if std is None or not math.isfinite(std) else f" +- {std:.1f}"
    return f"{abs(deg):.1f}{spread} deg {'down' if deg >= 0 else 'up'}"


def demo_row(report: dict) -> dict:
    """The README's capture-table figures of one report.json: frames, tracks, camera height and pitch
    (with the bootstrap std where estimated), per-stage ms, total s per frame, peak memory."""
    cg = report.get("camera_ground", {})
    est = cg.get("estimate") or {}
    t = report.get("timings_ms_per_frame_median", {})
    stage = {k: next((v for name, v in t.items() if name.startswith(k)), None) for k in STAGES}
    total = t.get("frame", t.get("total"))  # the whole frame's median, ms
    return {"frames": int(report["frames"]), "tracks": len(report["tracks"]),
            "height_m": float(cg["height_m"]), "height_std_m": est.get("height_std_m"),
            "pitch_deg": math.degrees(float(cg.get("pitch_rad", 0.0))), "pitch_std_deg": est.get("pitch_std_deg"),
            "stages_ms": stage, "total_s": None if total is None else total / 1e3,
            "peak_gb": float(report.get("peak_rss_mb", 0.0)) / 1024}


def format_row(name: str, row: dict) -> str:
    h = f"{row['height_m']:.2f}" + (f" +- {row['height_std_m']:.2f}" if row["height_std_m"] is not None else "")
    stages = " / ".join("-" if row["stages_ms"][k] is None else f"{row['stages_ms'][k]:.0f}" for k in STAGES)
    total = "-" if row["total_s"] is None else f"{row['total_s']:.2f} s"
    return (f"| {name} | {row['frames']} | {row['tracks']} | {h} m / {_pitch(row['pitch_deg'], row['pitch_std_deg'])} "
            f"| {stages} | {total} | | {row['peak_gb']:.1f} GB |")


_NUM = r"(-?\d+(?:\.\d+)?)"


def readme_demo_row(readme: str) -> dict:
    """frames, tracks, height (m), height std, pitch (deg down), pitch std of the README's demo row."""
    for line in readme.splitlines():
        if line.startswith("| demo (synthetic"):
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            m = re.fullmatch(rf"{_NUM} \+- {_NUM} m / {_NUM} \+- {_NUM} deg (down|up)", cells[3])
            if m is None:
                raise ValueError(f"README demo row: cannot read the camera cell {cells[3]!r}")
            sign = 1.0 if m.group(5) == "down" else -1.0
            return {"frames": int(cells[1]), "tracks": int(cells[2]), "height_m": float(m.group(1)),
                    "height_std_m": float(m.group(2)), "pitch_deg": sign * float(m.group(3)),
                    "pitch_std_deg": float(m.group(4))}
    raise ValueError("README has no '| demo (synthetic' row in its capture table")


# ------------------------------------------------------------------------------------------------
# Running
# ------------------------------------------------------------------------------------------------

def testdata_dir() -> Path | None:
    p = Path(os.environ.get("PERMO_TESTDATA", ROOT.parent / "shared" / "testdata"))
    return p if p.is_dir() else None


def run_section(s: Section, work: Path, testdata: Path | None) -> bool:
    print(f"\n## {s.heading}  [{s.name}]  ({os.popen('uptime').read().strip()})\n", flush=True)
    if s.testdata and testdata is None:
        print("skipped: ../shared/testdata is not here (set PERMO_TESTDATA)")
        return True
    env = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}", "ROOT": str(ROOT)}
    if testdata is not None:
        env.update(T=str(testdata), K=str(testdata / "kitti_object" / "training"))
    ok = True
    for cmd in s.commands:
        print(f"$ {cmd}", flush=True)
        t0 = time.perf_counter()
        r = subprocess.run(["bash", "-c", cmd], cwd=work, env=env, check=False)
        print(f"(exit {r.returncode}, {time.perf_counter() - t0:.0f} s wall)", flush=True)
        ok &= r.returncode == 0
    if s.report and (work / s.report).is_file():
        row = demo_row(json.loads((work / s.report).read_text()))
        print("\nREADME row (wall time not measured here):")
        print(format_row(s.name, row))
    return ok


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="readme_results", description=__doc__.split("\n\n")[0])
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--list", action="store_true", help="list the sections and their rough cost")
    g.add_argument("--only", metavar="NAMES", help="comma-separated section names (see --list)")
    g.add_argument("--all", action="store_true", help="every section (about 16 hours on 2 cores, 10 of them "
                                                       "the training ablation)")
    p.add_argument("--work", metavar="DIR", help="scratch folder to keep (default: a temporary one)")
    args = p.parse_args(argv)
    by_name = {s.name: s for s in SECTIONS}
    if args.list:
        for s in SECTIONS:
            print(f"{s.name:16s} ~{s.minutes:>4.0f} min  {'testdata ' if s.testdata else '         '}{s.heading}")
        return 0
    names = list(by_name) if args.all else [n.strip() for n in args.only.split(",") if n.strip()]
    unknown = [n for n in names if n not in by_name]
    if unknown:
        p.error(f"unknown section(s) {', '.join(unknown)}; choose from {', '.join(by_name)}")
    testdata = testdata_dir()
    with tempfile.TemporaryDirectory(prefix="readme_results.") as tmp:
        work = Path(args.work) if args.work else Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        failed = [n for n in names if not run_section(by_name[n], work, testdata)]
    if failed:
        print(f"\nfailed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
