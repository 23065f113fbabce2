"""Fingerprints of the product's outputs on three fixed inputs, to show that a change of structure left
them as they were (or to list every file that moved).

Runs ``permo-capture`` on the demo clip and on the first 40 frames of the Udacity dashcam clip, and
``permo perceive`` on KITTI object frame 000008, each into its own folder under OUT, then writes
``OUT/fingerprint.json``: the sha256 of every output file, and for each ``report.json`` the sha256 of
its content with the run-dependent keys (timings, memory, load, paths of the run) removed. Compare two
fingerprints with ``--compare A B``.

    python tools/output_fingerprint.py OUT [--testdata ../shared/testdata]
    python tools/output_fingerprint.py --compare OUT_BEFORE/fingerprint.json OUT_AFTER/fingerprint.json
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
# Keys whose values depend on the run, not on what was computed (timings, memory, machine load).
VOLATILE = ("time", "timing", "seconds", "memory", "rss", "load", "elapsed", "per_frame_s", "fps_measured",
            "started", "host", "python", "version")


def runs(testdata: Path) -> dict[str, list[str]]:
    dash = testdata / "dashcam_udacity"
    kitti = testdata / "kitti_object" / "training"
    return {
        "demo": [str(BIN / "permo-capture"), "--demo", "--out", "scene.usd", "--out", "scene.glb", "--out",
                 "scene.xosc", "--out", "scene.txt", "--report", "report.json", "--overwrite", "-q"],
        "dashcam": [str(BIN / "permo-capture"), str(dash / "test_video.mp4"), "--intrinsics",
                    str(dash / "camera_intrinsics.json"), "--max-frames", "40", "--out", "scene.usd", "--out",
                    "scene.glb", "--report", "report.json", "--overwrite", "-q"],
        "kitti": [str(BIN / "permo"), "perceive", str(kitti / "image_2" / "000008.png"), "--intrinsics",
                  str(kitti / "calib" / "000008.txt"), "--out", "pred.json", "--kitti", "pred.txt", "--viz",
                  "pred.png", "--overwrite", "-q"],
    }


def _strip(obj):
    if isinstance(obj, dict):
        return {k: _strip(v) for k, v in obj.items() if not any(w in k.lower() for w in VOLATILE)}
    if isinstance(obj, list):
        return [_strip(v) for v in obj]
    return obj


def digest(folder: Path) -> dict[str, str]:
    out = {}
    for f in sorted(p for p in folder.rglob("*") if p.is_file()):
        rel = str(f.relative_to(folder))
        if f.name.endswith("report.json"):
            text = json.dumps(_strip(json.loads(f.read_text())), sort_keys=True)
            out[rel + " (stable keys)"] = hashlib.sha256(text.encode()).hexdigest()
        else:
            out[rel] = hashlib.sha256(f.read_bytes()).hexdigest()
    return out


def fingerprint(out: Path, testdata: Path) -> dict:
    result = {}
    env = dict(os.environ, PYTHONHASHSEED="0")
    for name, cmd in runs(testdata).items():
        folder = out / name
        folder.mkdir(parents=True, exist_ok=True)
        print(f"{name}: {' '.join(cmd)}", flush=True)
        subprocess.run(cmd, cwd=folder, env=env, check=True)
        result[name] = digest(folder)
    (out / "fingerprint.json").write_text(json.dumps(result, indent=1, sort_keys=True))
    return result


def compare(a: dict, b: dict) -> list[str]:
    lines = []
    for run in sorted(set(a) | set(b)):
        fa, fb = a.get(run, {}), b.get(run, {})
        for f in sorted(set(fa) | set(fb)):
            if fa.get(f) != fb.get(f):
                state = "only before" if f not in fb else "only after" if f not in fa else "differs"
                lines.append(f"{run}/{f}: {state}")
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out", nargs="?", type=Path, help="folder for the runs and fingerprint.json")
    ap.add_argument("--testdata", type=Path, default=ROOT.parent / "shared" / "testdata",
                    help="the shared real test data (dashcam clip, KITTI object frames)")
    ap.add_argument("--compare", nargs=2, type=Path, metavar=("BEFORE", "AFTER"),
                    help="compare two fingerprint.json files; exit 1 when any file differs")
    args = ap.parse_args(argv)
    if args.compare:
        diff = compare(*(json.loads(p.read_text()) for p in args.compare))
        n = sum(len(v) for v in json.loads(args.compare[0].read_text()).values())
        print("\n".join(diff) if diff else f"all {n} outputs identical")
        return 1 if diff else 0
    if args.out is None:
        ap.error("give OUT, or --compare BEFORE AFTER")
    fingerprint(args.out, args.testdata)
    return 0


if __name__ == "__main__":
    sys.exit(main())
