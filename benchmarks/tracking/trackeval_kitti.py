"""The KITTI 2D-box tracking protocol, run by TrackEval itself (``trackeval.datasets.Kitti2DBox`` with
its HOTA, CLEAR and Identity metrics), so the numbers are the peers' numbers and not a re-implementation.

What the protocol does (TrackEval's ``Kitti2DBox``, class car): similarity is 2D box IoU; a result
box matched (IoU >= 0.5) to a Van, or to a car with occlusion > 2 or truncation > 0, is removed, as is
an unmatched result box at most 25 px tall or more than half inside a DontCare region; only the
remaining Car labels are scored. CLEAR (MOTA, IDSW, FP, FN) and Identity (IDF1) match at IoU 0.5,
HOTA averages over alpha = 0.05 .. 0.95.

TrackEval on PyPI (1.3.0, numpy-2 ready) declares ``opencv-python``, which would clash with this
project's ``opencv-python-headless``; the parts used here need only numpy and scipy, so it is installed
with ``pip install --no-deps trackeval==1.3.0`` (as CI does).

Protocol: docs/design.md#kitti-tracking-protocol.
"""

from __future__ import annotations

import contextlib
import io
import os
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from core.errors import InputError
from core.fsio import read_input_text


@dataclass(frozen=True)
class KittiScores:
    """TrackEval's combined scores over all sequences of a seqmap (class car)."""

    hota: float
    """HOTA, mean over the 19 alphas, in [0, 1]."""
    deta: float
    assa: float
    loca: float
    mota: float
    """CLEAR MOTA (can be negative)."""
    motp: float
    idf1: float
    idsw: int
    fp: int
    fn: int
    tp: int
    num_gt_dets: int
    num_gt_ids: int
    num_tracker_ids: int

    def as_dict(self) -> dict:
        return asdict(self)


def import_trackeval():
    """The ``trackeval`` package (it prints a line on import where optional extras are missing)."""
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            import trackeval
    except ImportError:
        raise InputError("the KITTI protocol needs TrackEval: pip install --no-deps trackeval==1.3.0") from None
    return trackeval


def read_seqmap(path: str | os.PathLike) -> list[tuple[str, int]]:
    """(sequence, number of frames) per line of a KITTI seqmap (``SEQ empty FIRST LAST_PLUS_ONE``)."""
    p = Path(path)
    lines = read_input_text(p, missing="no such seqmap file").splitlines()
    out = []
    for n, line in enumerate(lines, 1):
        f = line.split()
        if not f:
            continue
        if len(f) < 4:
            raise InputError(f"{p}:{n}: expected 'SEQ empty FIRST_FRAME NUM_FRAMES', found {line.strip()!r}")
        try:
            length = int(f[3])
        except ValueError:
            raise InputError(f"{p}:{n}: the frame count {f[3]!r} is not an integer") from None
        if length < 1:
            raise InputError(f"{p}:{n}: sequence {f[0]} has no frames")
        out.append((f[0], length))
    if not out:
        raise InputError(f"{p}: the seqmap lists no sequence")
    return out


def evaluate_kitti_2d(results_dir: str | os.PathLike, labels_dir: str | os.PathLike,
                      seqmap: list[tuple[str, int]]) -> KittiScores:
    """Score the result files ``results_dir/SEQ.txt`` (KITTI tracking rows) against
    ``labels_dir/SEQ.txt`` for every sequence of ``seqmap`` with TrackEval's KITTI 2D-box protocol."""
    trackeval = import_trackeval()
    labels_dir, results_dir = Path(labels_dir).resolve(), Path(results_dir).resolve()
    for seq, _ in seqmap:
        for d, what in ((labels_dir, "label"), (results_dir, "result")):
            if not (d / f"{seq}.txt").is_file():
                raise InputError(f"{d / (seq + '.txt')}: no {what} file for sequence {seq}")
    with tempfile.TemporaryDirectory(prefix="permo-trackeval-") as tmp:
        # TrackEval reads a fixed layout: GT/label_02/SEQ.txt beside GT/evaluate_tracking.seqmap.SPLIT,
        # and TRACKERS/NAME/data/SEQ.txt; links give it that layout without copying the data.
        gt = Path(tmp) / "gt"
        gt.mkdir()
        (gt / "label_02").symlink_to(labels_dir, target_is_directory=True)
        (gt / "evaluate_tracking.seqmap.val").write_text(
            "".join(f"{s} empty 000000 {n:06d}\n" for s, n in seqmap), encoding="utf-8")
        trk = Path(tmp) / "trackers" / "permo"
        trk.mkdir(parents=True)
        (trk / "data").symlink_to(results_dir, target_is_directory=True)
        eval_cfg = {"USE_PARALLEL": False, "BREAK_ON_ERROR": True, "RETURN_ON_ERROR": False, "LOG_ON_ERROR": None,
                    "PRINT_RESULTS": False, "PRINT_ONLY_COMBINED": True, "PRINT_CONFIG": False,
                    "TIME_PROGRESS": False, "DISPLAY_LESS_PROGRESS": True, "OUTPUT_SUMMARY": False,
                    "OUTPUT_EMPTY_CLASSES": False, "OUTPUT_DETAILED": False, "PLOT_CURVES": False}
        ds_cfg = {"GT_FOLDER": str(gt), "TRACKERS_FOLDER": str(trk.parent), "OUTPUT_FOLDER": str(Path(tmp) / "out"),
                  "TRACKERS_TO_EVAL": ["permo"], "CLASSES_TO_EVAL": ["car"], "SPLIT_TO_EVAL": "val",
                  "PRINT_CONFIG": False, "TRACKER_SUB_FOLDER": "data"}
        metrics = [trackeval.metrics.HOTA(), trackeval.metrics.CLEAR({"THRESHOLD": 0.5, "PRINT_CONFIG": False}),
                   trackeval.metrics.Identity({"THRESHOLD": 0.5, "PRINT_CONFIG": False})]
        try:
            # TrackEval reports progress on stdout and a bad file's traceback on stderr
            with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
                ev = trackeval.Evaluator(eval_cfg)
                res, _ = ev.evaluate([trackeval.datasets.Kitti2DBox(ds_cfg)], metrics)
        except trackeval.utils.TrackEvalException as e:
            raise InputError(f"TrackEval: {e}") from None
    r = res["Kitti2DBox"]["permo"]["COMBINED_SEQ"]["car"]
    h, c, i, n = r["HOTA"], r["CLEAR"], r["Identity"], r["Count"]
    return KittiScores(
        hota=float(np.mean(h["HOTA"])), deta=float(np.mean(h["DetA"])), assa=float(np.mean(h["AssA"])),
        loca=float(np.mean(h["LocA"])), mota=float(c["MOTA"]), motp=float(c["MOTP"]), idf1=float(i["IDF1"]),
        idsw=int(c["IDSW"]), fp=int(c["CLR_FP"]), fn=int(c["CLR_FN"]), tp=int(c["CLR_TP"]),
        num_gt_dets=int(n["GT_Dets"]), num_gt_ids=int(n["GT_IDs"]), num_tracker_ids=int(n["IDs"]))
