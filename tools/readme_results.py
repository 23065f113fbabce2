"""Generate docs/results.md, the detailed results, by running its commands; check it against today's code.

    .venv/bin/python tools/readme_results.py --list                     # sections, with their rough cost
    .venv/bin/python tools/readme_results.py --write --only demo,kitti  # rerun sections, rewrite their blocks
    .venv/bin/python tools/readme_results.py --check                    # rerun the cheap sections and compare
    .venv/bin/python tools/readme_results.py --check --only detect      # ... or the named ones

Each section of docs/results.md holds one generated block (between ``<!-- results:NAME -->`` and
``<!-- /results:NAME -->``): the date, commit, CPU count and load average it ran under, then every
command of the section as a shell line with its own output (``permo`` and ``permo-capture`` of this
venv, run in a scratch folder; ``--work DIR`` keeps it). The prose around the blocks says what the
figures mean. ``--check`` reruns sections and fails where a figure differs from the block (timings and
memory within a factor of :data:`TIMING_TOLERANCE`, everything else to the last printed digit), and
where a headline figure of the README's results table is not in the block it links. Sections that
need the third-party evaluation data (``PERMO_TESTDATA``) are skipped, saying so, where it is absent.

tests/tools/test_readme_results.py checks that every section has its block and that every command
here is accepted by the command-line parsers; tests/scenes/test_readme_demo.py checks the demo row.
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

from core.fsio import user_cache_root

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
# Earlier trees of this repository, checked out inside the work folder for the before/after rows.
OLD_TREE = "tree-"
V3 = "--weights $ROOT/perceive/data/dense_v3.pt"
# dense_v4 with its own position regressor: the tables measured with it, and its column of the dense table.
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


DEMO_CLIP_DIR = "\"$(python -c 'from scenes.capture_run import demo_clip; print(demo_clip().parent)')\""
FUSION_OPTIONS = ("", " --fusion joint_exposure=false", " --fusion sharpness_power=1", " --fusion sharpness_power=2",
                  " --fusion sharpness_power=1 --fusion blur_ratio=0.25", " --fusion deshade=true",
                  " --fusion deshade=true --fusion specular_ratio=1.5")
"""The texture-fusion section's option sets of ``permo eval texture --holdout-views``."""


@dataclass(frozen=True)
class Section:
    """One section of docs/results.md: its commands, whose outputs make its generated block."""

    name: str
    """Short name for --only."""
    heading: str
    """The README heading (or bold paragraph) it regenerates."""
    minutes: float
    """Rough cost on the 2-core development machine, minutes."""
    testdata: bool
    """Needs the third-party evaluation data (``PERMO_TESTDATA``)."""
    commands: tuple[str, ...]
    """Shell lines, as in the README; $K is the KITTI object folder, $T the testdata folder, $ROOT the
    checkout."""
    report: str | None = None
    """A capture report.json (relative to the work folder) to print as a README row."""


SECTIONS: tuple[Section, ...] = (
    Section("model", "Vehicle model", 1, False,
            ("permo template info",
             "permo template build-basis --out vehicle_model_v1.npz --seed 0")),
    Section("cad", "Template-to-CAD alignment", 20, True,
            (("permo basis build --cad $T/apollocar3d_models --out basis_all.npz --report build_report.json "
             "--cache aligned.npz"),
             "permo basis eval  --cad $T/apollocar3d_models --leave-out 6 --cache aligned.npz")),
    Section("synth", "Synthetic data", 2, False, ("permo bench synth --count 20 --repeats 3",)),
    Section("realism", "Synthetic realism", 10, True,
            (f"[ -d {OLD_TREE}46630b0 ] || git -C $ROOT worktree add --detach $PWD/{OLD_TREE}46630b0 46630b0",
             f"[ -f REALISM_BEFORE/manifest.json ] || PYTHONPATH={OLD_TREE}46630b0 permo synth images --out REALISM_BEFORE --count 100 --seed 300",
             "[ -f REALISM_AFTER/manifest.json ] || permo synth images --out REALISM_AFTER --count 100 --seed 300",
             "permo eval detect --images REALISM_BEFORE/image_2 --labels REALISM_BEFORE/label_2 --json",
             "permo eval detect --images REALISM_AFTER/image_2 --labels REALISM_AFTER/label_2 --json",
             "permo eval detect --images $K/image_2 --labels $K/label_2 --json")),
    Section("detect", "Detection", 3, True,
            tuple(f"permo eval detect --images $K/image_2 --labels $K/label_2 --preset {p} --repeats 3"
                  for p in ("default", "fast", "tiled", "multiscale"))),
    # The README measured the tight boxes with dense_v3.pt (the masks give the tight boxes).
    Section("tight-boxes", "Detection: tight boxes", 2, True,
            tuple(f"permo eval detect --images $K/image_2 --labels $K/label_2 --iou {iou}{tight}"
                  for iou in ("0.5", "0.7") for tight in ("", " --tight-boxes"))),
    # v5 (shipped) column; the v3 and v4 columns are the same commands with their weights (the real-photo
    # rows of v3 and v4 were measured before and are not rerun here). The KITTI rows of that table come
    # from the "kitti" section, the initial-position row from "position".
    Section("dense", "Dense network", 30, True,
            (VAL, "permo eval dense --data VAL --max-images 100", f"permo eval dense --data VAL --max-images 100 {V4}",
             f"permo eval dense --data VAL --max-images 100 {V3}",
             REAL_PARTS, f"{REAL_PARTS} --boxes detector", f"{REAL_PARTS} {V3}",
             CITYSCAPES, f"{CITYSCAPES} {V3}",
             KITTI_PERCEIVE.replace("-q --overwrite", f"-q --overwrite {V3}"), KITTI_POSE)),
    Section("real-masks", "Dense network: real photos", 1, True, (CITYSCAPES + " --viz cs.png",)),
    Section("position", "Dense network: initial position, learned against geometric", 60, False,
            (VAL, DATA600,
             "permo train-position --data DATA600 --val VAL --max-images 600 --epochs 300 --seed 0 --out position_run")),
    # Rows 1-4 and the "old renders" rows were trained and validated on renders of the renderer before
    # the realism work (commit 46630b0), made from a worktree of that commit; the realism row on the
    # renderer of commit 527f206 (later renderer changes make other pixels).
    Section("train-ablation", "Dense network: ablation at a matched budget", 600, True,
            (*(f"[ -d {OLD_TREE}{c} ] || git -C $ROOT worktree add --detach $PWD/{OLD_TREE}{c} {c}" for c in ("46630b0", "527f206")),
             *(f"[ -f {d}/manifest.json ] || PYTHONPATH={OLD_TREE}{c} permo synth images --out {d} --count {n} --seed {seed}"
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
               for r in ("ablation_lite0_8", "ablation_lite0_8_realism") for v in ("VAL_OLD", "VAL_REAL")))),
    Section("fit", "Pose and shape: the paper's ablation", 15, False,
            (VAL,
             "permo eval fit --data VAL --dense gt --presets A,A+B,A+B+C,lm --max-images 15",
             f"permo eval fit --data VAL --dense net --presets A,A+B,A+B+C,lm --max-images 15 {V3}",
             "permo bench fit --repeats 5",
             "permo bench perceive --vehicles 10 --repeats 5")),
    Section("fit-joint", "Pose and shape: least squares against the joint optimisation with Es", 30, False,
            (VAL, *(f"permo eval fit --data VAL --dense {d} --presets lm,joint --max-images 4" for d in ("net", "gt")))),
    Section("fit-ablation", "Pose and shape: the fitting steps one by one, on held-out synthetic data",
            15, False, (VAL, "permo eval fit --data VAL --ablation")),
    Section("kitti", "Real KITTI frames", 2, True, (KITTI_PERCEIVE, KITTI_POSE)),
    Section("kitti-ablation", "Real KITTI frames: the fitting steps one by one", 5, True,
            ("permo eval pose --ablation $K --kitti-sampling interp",
             "permo eval pose --ablation $K --kitti-sampling interp --ground planes")),
    Section("perceive-folder", "permo perceive on a folder: start-up and per-frame cost", 8, True,
            ("permo bench perceive-folder --images $K/image_2 --intrinsics $K/calib --repeats 5",)),
    Section("texture", "Texture", 10, False,
            ("[ -f TEX/manifest.json ] || permo synth images --out TEX --count 20 --seed 7",
             "permo eval texture --data TEX", CLIP, "permo eval texture --video CLIP --frames 8")),
    Section("texture-holdout", "Texture: held-out views of real and synthetic clips", 12, True,
            ("permo-capture --demo --out demo/scene.usd -q --overwrite",
             *(f"permo eval texture --video demo/scene.permo.json --holdout-views{r}" for r in ("", " --relit")),
             *(("permo eval texture --video \"$(python -c 'from scenes.capture_run import demo_clip; "
                f"print(demo_clip().parent)')\" --holdout-views{r}") for r in ("", " --relit")),
             ("permo-capture $T/dashcam_udacity/test_video.mp4 --intrinsics $T/dashcam_udacity/camera_intrinsics.json "
              "--out dash/scene.usd -q --overwrite"),
             *(f"permo eval texture --video dash/scene.permo.json --holdout-views{r}" for r in ("", " --relit")))),
    Section("texture-fusion", "Texture: best pixels and speed", 35, True,
            ("permo-capture --demo --out demo/scene.usd -q --overwrite",
             ("permo-capture $T/dashcam_udacity/test_video.mp4 --intrinsics $T/dashcam_udacity/camera_intrinsics.json "
              "--out dash/scene.usd -q --overwrite"),
             *(f"permo eval texture --video {clip} --holdout-views{opts}"
               for opts in (*FUSION_OPTIONS, *(f" --relit{o}" for o in FUSION_OPTIONS if o == "" or "deshade" in o))
               for clip in (DEMO_CLIP_DIR, "demo/scene.permo.json", "dash/scene.permo.json")))),
    Section("track", "Tracking", 2, False,
            ("permo eval track --synthetic", "permo eval track --synthetic --ego-speed 8")),
    Section("track-kitti", "Tracking: peer benchmark, KITTI tracking val on PointRCNN detections", 3, True,
            (f"{KITTI_TRACK} --baseline ab3dmot",)),
    Section("capture-eval", "Tracking: through the whole capture", 50, False,
            (*(f"permo eval capture --synthetic --frames 60 --seed {s}{' --ego-motion' if drive else ''} "
               f"--detector {d} --camera-motion {'estimate' if drive else 'static'} "
               f"--out capture_{s}_{'driving' if drive else 'static'}_{d}.json"
               for d in ("gt", "ssd-mobilenet") for s in (0, 1) for drive in (False, True)),
             "permo eval capture --synthetic --frames 60 --seed 1",
             "permo eval capture --synthetic --frames 60 --seed 0 --ego-motion")),
    Section("capture-steps", "Tracking: what the refit and the export check each do", 8, False,
            tuple(f"permo eval capture --synthetic --frames 60 --seed 0 --detector gt --camera-motion static{extra}"
                  for extra in ("", " --no-plausibility", " --no-refit --no-plausibility"))),
    Section("camera-height", "Camera height self-calibration", 16, True,
            ("permo eval ground --kitti $T/kitti_object --detector gt",
             "permo eval ground --kitti $T/kitti_object --detector ssd-mobilenet --contact centre",
             "permo eval ground --kitti $T/kitti_object --detector ssd-mobilenet --contact anchored",
             *(f"permo eval capture --synthetic --frames 60 --seed {s}{' --ego-motion' if drive else ''} --detector gt "
               f"--camera-motion {'estimate' if drive else 'static'} --camera-height estimate"
               for s in (0, 1) for drive in (False, True)))),
    Section("ego", "Tracking: ego-motion", 6, False,
            (CLIP, "permo eval ego --clip CLIP", "permo eval ego --clip CLIP --bundle on",
             "[ -f STOPGO/manifest.json ] || permo synth video --out STOPGO --frames 60 --seed 1 --ego-motion",
             "permo eval ego --clip STOPGO", "permo eval ego --clip STOPGO --bundle on")),
    Section("lanes", "Scenario road: lanes from the video", 6, True,
            (*(f"[ -f LANES{s}/manifest.json ] || permo synth video --out LANES{s} --frames 20 --fps 5 --seed {s}{m}"
               for s, m in ((0, " --ego-motion"), (1, ""), (4, ""))),
             "permo eval lanes --clip LANES0 --clip LANES1 --clip LANES4",
             ("permo-capture $T/dashcam_udacity/test_video.mp4 --intrinsics $T/dashcam_udacity/camera_intrinsics.json "
              "--no-texture --out lanes_dash/scene.xosc --report lanes_dash/report.json -q --overwrite"),
             "permo scene info lanes_dash/scene.permo.json")),
    Section("fill", "Scene editing: background fill", 17, False,
            ("permo scene fill-psnr --seed 0 --frames 40", "permo scene fill-psnr --seed 0 --frames 40 --ego-motion")),
    Section("demo", "Capture end to end: demo", 2, False, (DEMO,), report="report.json"),
    Section("dashcam", "Capture end to end: Udacity dashcam", 2, True, (DASHCAM,),
            report="dash.json"),
    Section("quality", "Capture end to end: label-free quality figures", 6, True,
            (("mkdir -p q_demo && cd q_demo && permo-capture --demo --out scene.usd --out scene.glb --out scene.xosc "
              "--out tracks.txt --preview preview.mp4 --report report.json --overwrite"),
             ("mkdir -p q_dash && cd q_dash && permo-capture $T/dashcam_udacity/test_video.mp4 --intrinsics "
              "$T/dashcam_udacity/camera_intrinsics.json --max-frames 40 --out scene.usd --preview preview.mp4 "
              "--report report.json --overwrite"),
             "permo eval capture --synthetic --frames 40 --seed 0 --json")),
    Section("bench-capture", "Capture end to end: benchmark", 20, False,
            ("permo bench capture --frames 20 --repeat 3 --memory-frames 100,1000",)),
)

def table_key(header_row: str) -> str:
    """A README table's name: the first two cells of its header row, e.g. ``"preset | easy"``."""
    cells = [c.strip() for c in header_row.strip().strip("|").split("|")]
    return " | ".join(cells[:2])


def results_tables(results: str) -> list[str]:
    """:func:`table_key` of every table in docs/results.md, in order."""
    lines = results.splitlines()
    sep = re.compile(r"^\|(\s*:?-{3,}:?\s*\|)+\s*$")
    return [table_key(lines[i - 1]) for i in range(1, len(lines)) if sep.match(lines[i]) and lines[i - 1].startswith("|")]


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


def readme_demo_row(results: str) -> dict:
    """frames, tracks, height (m), height std, pitch (deg down), pitch std of the demo row of
    docs/results.md's demo block (the row :func:`format_row` wrote)."""
    body = read_block(results, "demo") or ""
    for line in body.splitlines():
        if line.startswith("| demo |"):
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            m = re.fullmatch(rf"{_NUM}(?: \+- {_NUM})? m / {_NUM}(?: \+- {_NUM})? deg (down|up)", cells[3])
            if m is None:
                raise ValueError(f"docs/results.md demo row: cannot read the camera cell {cells[3]!r}")
            sign = 1.0 if m.group(5) == "down" else -1.0
            return {"frames": int(cells[1]), "tracks": int(cells[2]), "height_m": float(m.group(1)),
                    "height_std_m": float(m.group(2) or 0.0), "pitch_deg": sign * float(m.group(3)),
                    "pitch_std_deg": float(m.group(4) or 0.0)}
    raise ValueError("docs/results.md's demo block has no '| demo |' row: run tools/readme_results.py --write --only demo")


# ------------------------------------------------------------------------------------------------
# Running
# ------------------------------------------------------------------------------------------------

def testdata_dir() -> Path | None:
    p = Path(os.environ.get("PERMO_TESTDATA", ROOT.parent / "shared" / "testdata"))
    return p if p.is_dir() else None


# ------------------------------------------------------------------------------------------------
# docs/results.md: one generated block per section
# ------------------------------------------------------------------------------------------------

RESULTS = ROOT / "docs" / "results.md"
RECORDED = "<!-- recorded -->"
"""First line of a block whose figures were written down from an earlier run rather than generated by
--write with this script; --check cannot compare it and says so."""
TIMING_TOLERANCE = 2.0
"""--check: a timing or memory figure may differ from the recorded one by this factor either way (load
and machine differ); every other figure must agree to the last printed digit."""


def block_re(name: str) -> re.Pattern:
    return re.compile(rf"(<!-- results:{re.escape(name)} -->\n)(.*?)(<!-- /results:{re.escape(name)} -->)", re.DOTALL)


def read_block(text: str, name: str) -> str | None:
    m = block_re(name).search(text)
    return None if m is None else m.group(2)


def replace_block(text: str, name: str, body: str) -> str:
    if block_re(name).search(text) is None:
        raise KeyError(f"docs/results.md has no block for section {name!r} (add '<!-- results:{name} -->' "
                       f"and '<!-- /results:{name} -->' where it belongs)")
    return block_re(name).sub(lambda m: m.group(1) + body + m.group(3), text, count=1)


@dataclass(frozen=True)
class Run:
    """One command of a section as it ran: its shell line, its standard output and exit status."""

    command: str
    output: str
    returncode: int
    wall_s: float


def _load() -> str:
    return f"{os.getloadavg()[0]:.1f}"


def _commit() -> str:
    r = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], check=False,
                       capture_output=True, text=True)
    dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
                           check=False, capture_output=True, text=True).stdout.strip()
    return (r.stdout.strip() or "unknown") + (" with uncommitted changes" if dirty else "")


def run_section(s: Section, work: Path, testdata: Path | None) -> list[Run] | None:
    """Run a section's commands in ``work``; their output goes to the terminal and is kept. None when the
    section needs the third-party data and it is not here."""
    print(f"\n## {s.heading}  [{s.name}]  (load {_load()})\n", flush=True)
    if s.testdata and testdata is None:
        print("skipped: the third-party data is not here (set PERMO_TESTDATA)")
        return None
    env = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}", "ROOT": str(ROOT)}
    if testdata is not None:
        env.update(T=str(testdata), K=str(testdata / "kitti_object" / "training"))
    runs = []
    for cmd in s.commands:
        print(f"$ {cmd}", flush=True)
        t0 = time.perf_counter()
        r = subprocess.run(["bash", "-c", cmd], cwd=work, env=env, check=False, stdout=subprocess.PIPE, text=True)
        sys.stdout.write(r.stdout)
        # The evaluation data's folder and the user cache are this machine's: the docs name them as
        # the commands do, $T, and as the variable that moves the cache, $PERMO_CACHE.
        out = r.stdout if testdata is None else r.stdout.replace(str(testdata), "$T")
        out = out.replace(str(user_cache_root()), "$PERMO_CACHE")
        runs.append(Run(cmd, out, r.returncode, time.perf_counter() - t0))
        print(f"(exit {r.returncode}, {runs[-1].wall_s:.0f} s wall)", flush=True)
    if s.report and (work / s.report).is_file():
        row = demo_row(json.loads((work / s.report).read_text()))
        runs.append(Run(f"# the capture table's row, from {s.report}", format_row(s.name, row) + "\n", 0, 0.0))
        print(runs[-1].output)
    return runs


def render_block(s: Section, runs: list[Run], load_before: str) -> str:
    """The Markdown of a generated block: when, where and under which load, then each command with its output."""
    stamp = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    total = sum(r.wall_s for r in runs)
    stamp_line = (f"*Generated by `tools/readme_results.py --write --only {s.name}` on {stamp}, commit {_commit()}, "
                  f"{os.cpu_count()} CPUs, load average {load_before} before and {_load()} after; {total:.0f} s.*")
    out = [stamp_line, ""]
    for r in runs:
        out += ["```", f"$ {r.command}", r.output.rstrip("\n"), "```", ""]
    return "\n".join(out)


# Paths (the scratch folder's random name) and clock times carry digits that are no figures.
_NOISE = re.compile(r"\S*/\S*|\d\d:\d\d(:\d\d)?|\d{4}-\d\d-\d\d|load average \d+(\.\d+)?")
_FIGURE = re.compile(r"(?<![\w.])[-+]?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?")
_TIMING = re.compile(r"\b(ms|s|min|wall|time|times|fps|frames/s|per frame|rss|memory|mb|gb|mib|load|cpu)\b", re.IGNORECASE)


def figures(line: str) -> list[str]:
    """The numbers of one output line, paths and clock times left out."""
    return _FIGURE.findall(_NOISE.sub(" ", line))


def _agree(old: str, new: str, timing: bool) -> bool:
    a, b = float(old), float(new)
    if timing:
        return a == b or (a > 0 and b > 0 and 1 / TIMING_TOLERANCE <= b / a <= TIMING_TOLERANCE) or abs(a - b) < 1
    decimals = len(old.split(".")[1]) if "." in old and "e" not in old.lower() else 0
    return abs(a - b) <= 1.01 * 10.0 ** -decimals


def _timing_columns(header: str, n: int) -> list[bool]:
    """For a table row of ``n`` figures under ``header`` (a line of column names), which figures sit in
    a timing column, the row's figures aligned with the header's last ``n`` names (rows start with a
    name that may hold spaces, the figures fill the columns to the right)."""
    names = header.split()[-n:] if n else []
    return [False] * (n - len(names)) + [bool(_TIMING.search(w)) for w in names]


def compare_outputs(recorded: str, fresh: str) -> list[str]:
    """Differences between a recorded command output and a fresh one, figure by figure and line by line
    (timing and memory lines, and timing columns of a table, within :data:`TIMING_TOLERANCE`)."""
    def with_headers(text: str) -> list[tuple[str, str]]:
        rows, header = [], ""
        for ln in text.splitlines():
            if figures(ln):
                rows.append((ln, header))
            elif ln.strip():
                header = ln
        return rows

    old, new = with_headers(recorded), with_headers(fresh)
    if len(old) != len(new):
        return [f"{len(old)} lines with figures recorded, {len(new)} now"]
    diffs = []
    for (lo, header), (ln, _) in zip(old, new):
        fo, fn = figures(lo), figures(ln)
        timing = [True] * len(fo) if _TIMING.search(lo) else _timing_columns(header, len(fo))
        if len(fo) != len(fn) or not all(_agree(a, b, t) for a, b, t in zip(fo, fn, timing)):
            diffs.append(f"recorded: {lo.strip()}\n      now: {ln.strip()}")
    return diffs


def block_outputs(body: str) -> list[tuple[str, str]]:
    """(command, output) of every fenced command in a generated block."""
    pairs = []
    for fence in re.findall(r"```\n(.*?)```", body, re.DOTALL):
        first, _, rest = fence.partition("\n")
        if first.startswith("$ "):
            pairs.append((first[2:], rest))
    return pairs


def check_section(s: Section, runs: list[Run], results: str) -> list[str]:
    body = read_block(results, s.name)
    if body is None:
        return [f"docs/results.md has no block for {s.name}"]
    if body.startswith(RECORDED):
        return [f"{s.name}: its block is recorded, not generated; run --write --only {s.name} first"]
    recorded = dict(block_outputs(body))
    problems = []
    for r in runs:
        if r.returncode != 0:
            problems.append(f"{s.name}: `{r.command}` exited {r.returncode}")
        elif r.command not in recorded:
            problems.append(f"{s.name}: `{r.command}` is not in the recorded block (the commands changed)")
        else:
            problems += [f"{s.name}: {d}" for d in compare_outputs(recorded[r.command], r.output)]
    return problems


# ------------------------------------------------------------------------------------------------
# The README's results table: each headline figure must be in the block it links to
# ------------------------------------------------------------------------------------------------

_LINK = re.compile(r"\]\(docs/results\.md#([\w-]+)\)")


def readme_claims(readme: str) -> list[tuple[str, str, list[str]]]:
    """(capability, section, figures) of every row of the README's results table (the rows that link a
    docs/results.md section)."""
    claims = []
    for line in readme.splitlines():
        m = _LINK.search(line)
        if line.startswith("|") and m:
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            claims.append((cells[0], m.group(1), figures(cells[1])))
    return claims


def readme_mismatches(readme: str, results: str) -> list[str]:
    """README headline figures that the linked docs/results.md block does not contain."""
    out = []
    for what, name, figs in readme_claims(readme):
        body = read_block(results, name)
        if body is None:
            out.append(f"README '{what}' links docs/results.md#{name}, which has no block")
            continue
        have = set(figures(body))
        missing = [f for f in figs if f not in have]
        if missing:
            out.append(f"README '{what}': {', '.join(missing)} not in docs/results.md#{name}")
    return out


CHEAP_MINUTES = 3
"""--check without --only reruns the sections estimated at this many minutes or fewer."""


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="readme_results", description=__doc__.split("\n\n")[0])
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--list", action="store_true", help="list the sections and their rough cost")
    g.add_argument("--write", action="store_true", help="run the sections (--only, or all) and write their "
                                                        "blocks of docs/results.md")
    g.add_argument("--check", action="store_true", help="rerun the sections (--only, default: the cheap ones) "
                                                        "and fail where a figure differs from docs/results.md")
    p.add_argument("--only", metavar="NAMES", help="comma-separated section names (see --list)")
    p.add_argument("--work", metavar="DIR", help="scratch folder to keep (default: a temporary one)")
    args = p.parse_args(argv)
    by_name = {s.name: s for s in SECTIONS}
    if args.list:
        for s in SECTIONS:
            print(f"{s.name:16s} ~{s.minutes:>4.0f} min  {'testdata ' if s.testdata else '         '}{s.heading}")
        return 0
    if args.only:
        names = [n.strip() for n in args.only.split(",") if n.strip()]
    else:
        names = [s.name for s in SECTIONS if args.write or s.minutes <= CHEAP_MINUTES]
    unknown = [n for n in names if n not in by_name]
    if unknown:
        p.error(f"unknown section(s) {', '.join(unknown)}; choose from {', '.join(by_name)}")
    testdata = testdata_dir()
    problems = readme_mismatches((ROOT / "README.md").read_text(), RESULTS.read_text()) if args.check else []
    with tempfile.TemporaryDirectory(prefix="readme_results.") as tmp:
        work = Path(args.work) if args.work else Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        for n in names:
            load = _load()
            runs = run_section(by_name[n], work, testdata)
            if runs is None:
                continue
            if args.check:
                problems += check_section(by_name[n], runs, RESULTS.read_text())
            elif all(r.returncode == 0 for r in runs):
                write_text(RESULTS, replace_block(RESULTS.read_text(), n, render_block(by_name[n], runs, load)))
                print(f"wrote the {n} block of docs/results.md")
            else:
                problems.append(f"{n}: a command failed; its block is left as it was")
    for line in problems:
        print(line, file=sys.stderr)
    return 1 if problems else 0


def write_text(path: Path, text: str) -> None:
    tmp = path.with_suffix(".md.part")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


if __name__ == "__main__":
    sys.exit(main())
