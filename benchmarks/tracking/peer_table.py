"""The side-by-side table of the peer benchmark: trackers on the same loaded KITTI detections, each
scored by TrackEval's KITTI 2D-box protocol (:mod:`benchmarks.tracking.trackeval_kitti`, on the rows
of its single operating point) and by AB3DMOT's 3D protocol (:mod:`benchmarks.tracking.kitti3d`, on
all its tracks: the sAMOTA sweep sets its own thresholds on the mean track score).
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from benchmarks.tracking.kitti3d import Kitti3DScores, evaluate_kitti_3d
from benchmarks.tracking.kitti_benchmark import (
    BenchmarkRun,
    Projection,
    SequenceDetections,
    TrackFn,
    run_sequences,
)
from benchmarks.tracking.trackeval_kitti import KittiScores, evaluate_kitti_2d
from perceive.formats.kitti_tracking import KittiTrackingRow, read_kitti_tracking

RowFilter = Callable[[list[KittiTrackingRow]], list[KittiTrackingRow]]


@dataclass(frozen=True)
class Entry:
    """One tracker of the table."""

    name: str
    track_fn: TrackFn
    output_filter: RowFilter | None = None
    """Rows kept for the 2D protocol's single operating point (None: all)."""
    sweep_fn: TrackFn | None = None
    """The rows of the 3D protocol, whose confidence sweep sets its own thresholds (None: the rows of
    ``track_fn`` before ``output_filter``)."""


@dataclass(frozen=True)
class PeerRow:
    """One tracker's figures."""

    name: str
    run: BenchmarkRun
    kitti_2d: KittiScores
    kitti_3d: Kitti3DScores


def peer_table(loaded: list[tuple[SequenceDetections, Projection]], labels_dir: str | os.PathLike,
               seqmap: list[tuple[str, int]], entries: list[Entry],
               results_dir: str | os.PathLike | None = None) -> list[PeerRow]:
    """Run and score every entry; the first entry's 2D result files are kept in ``results_dir``."""
    labels_dir = Path(labels_dir)
    gt = {seq: read_kitti_tracking(labels_dir / f"{seq}.txt") for seq, _ in seqmap}
    out = []
    for k, e in enumerate(entries):
        with tempfile.TemporaryDirectory(prefix="permo-kitti-") as tmp:
            out_dir = Path(results_dir) if (results_dir is not None and k == 0) else Path(tmp)
            run = run_sequences(loaded, e.track_fn, out_dir, e.output_filter)
            s2 = evaluate_kitti_2d(out_dir, labels_dir, seqmap)
        sweep = run.rows if e.sweep_fn is None else {d.name: e.sweep_fn(d, p) for d, p in loaded}
        out.append(PeerRow(e.name, run, s2, evaluate_kitti_3d(gt, sweep, seqmap)))
    return out


def table_lines(rows: list[PeerRow]) -> list[str]:
    """The table as text lines (fps: frames per CPU second of the tracker)."""
    w = max(len(r.name) for r in rows)
    head = (f"{'tracker':<{w}}  {'HOTA':>6} {'MOTA':>6} {'IDF1':>6} {'IDSW':>5} {'FP':>5} {'FN':>5}  "
            f"{'sAMOTA':>6} {'AMOTA':>6} {'MOTA3D':>6} {'fps':>6}")
    lines = [head]
    for r in rows:
        a, b = r.kitti_2d, r.kitti_3d
        lines.append(f"{r.name:<{w}}  {a.hota:6.4f} {a.mota:6.4f} {a.idf1:6.4f} {a.idsw:5d} {a.fp:5d} {a.fn:5d}  "
                     f"{b.samota:6.4f} {b.amota:6.4f} {b.mota:6.4f} {r.run.fps:6.0f}")
    return lines
