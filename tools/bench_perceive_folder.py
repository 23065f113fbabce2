"""Start-up and per-frame cost of ``permo perceive DIR --out-dir OUT`` (one process for a folder).

    .venv/bin/python tools/bench_perceive_folder.py --images K/image_2 --intrinsics K/calib

Runs the command on the folder's first image alone and on the whole folder, each in a fresh process,
and prints: wall time to the first result (from the JSON files' write times) and the per-frame wall
time (median gap between results); CPU time of each process (user + sys, from rusage), the CPU time per
frame ((CPU(all) - CPU(one)) / (n - 1)) and the CPU start-up (CPU(one) minus one frame). On a shared
machine the wall numbers grow with the load (printed, from os.getloadavg) while the CPU numbers do not.
"""

from __future__ import annotations

import argparse
import itertools
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

BIN = Path(sys.executable).parent
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")


def run(inputs: list[str], intrinsics: str, out: Path) -> tuple[float, float, list[float]]:
    """(wall s, CPU s, sorted JSON write times in s after the start) of one permo perceive process."""
    shutil.rmtree(out, ignore_errors=True)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.time()
    subprocess.run([str(BIN / "permo"), "perceive", *inputs, "--intrinsics", intrinsics, "--out-dir", str(out), "-q"],
                   check=True)
    wall = time.time() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, sorted(f.stat().st_mtime - t0 for f in out.glob("*.json"))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="bench_perceive_folder", description=__doc__.split("\n\n")[0])
    p.add_argument("--images", required=True, metavar="DIR", help="folder of images (at least 3)")
    p.add_argument("--intrinsics", required=True, metavar="PATH", help="calib file, or folder of per-stem calibs")
    args = p.parse_args(argv)
    images = sorted(f for f in Path(args.images).iterdir() if f.suffix.lower() in IMAGE_SUFFIXES)
    if len(images) < 3:
        p.error(f"{args.images} holds {len(images)} images; at least 3 are needed")
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="bench_perceive.") as tmp:
        w1, c1, _ = run([str(images[0])], args.intrinsics, Path(tmp) / "one")
        wn, cn, times = run([args.images], args.intrinsics, Path(tmp) / "all")
    n = len(times)
    per = statistics.median(b - a for a, b in itertools.pairwise(times))
    cpu_per = (cn - c1) / (n - 1)
    print(f"1 image: wall {w1:.2f} s, CPU {c1:.2f} s")
    print(f"{n} images: wall {wn:.2f} s, CPU {cn:.2f} s; first result at {times[0]:.2f} s, then {per:.2f} s per frame")
    print(f"start-up (time to the first result minus one frame): wall {times[0] - per:.2f} s, CPU {c1 - cpu_per:.2f} s; "
          f"CPU per frame {cpu_per:.2f} s")
    print(f"load average {load0:.1f} before, {os.getloadavg()[0]:.1f} after ({os.cpu_count()} cores)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
