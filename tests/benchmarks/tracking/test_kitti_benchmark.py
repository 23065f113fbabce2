"""The peer benchmark: P2 from the detections, TrackEval's KITTI 2D-box protocol on a hand-made case
whose scores are worked out below, ``permo eval track --kitti-detections`` end to end, and the real
KITTI val sequences against AB3DMOT."""

from __future__ import annotations

import json

import numpy as np
import pytest

from benchmarks.tracking.kitti_benchmark import (
    box_corners_cam,
    estimate_projection,
    project_boxes,
    read_detections,
)
from core.errors import InputError
from permo_cli.common import run_command
from permo_cli.main import build_permo_parser

P2 = np.array([[721.5377, 0, 609.5593, 44.85728], [0, 721.5377, 172.854, 0.2163791], [0, 0, 1, 0.002745884]])
W, H = 1242, 375


def _trackeval():
    import contextlib
    import io

    with contextlib.redirect_stdout(io.StringIO()):
        return pytest.importorskip("trackeval")


def _main(argv):
    args = build_permo_parser("eval").parse_args(argv)
    return run_command("permo", args.func, args)


def _box_rows(frame, hwl_xyz_ry):
    """(N, 15) detection rows of 3D boxes with their clipped P2 projections (score 5)."""
    a = np.array(hwl_xyz_ry, dtype=np.float64).reshape(-1, 7)
    rows = np.zeros((len(a), 15))
    rows[:, 0], rows[:, 1], rows[:, 6], rows[:, 7:14] = frame, 2, 5.0, a
    rows[:, 2:6] = np.clip(project_boxes(P2, box_corners_cam(rows)), 0, [W - 1, H - 1] * 2)
    return rows


def _write_dets(path, rows):
    path.write_text("".join(",".join(f"{v:.6f}" for v in r) + "\n" for r in rows))


def test_p2_is_recovered_from_the_detections_boxes(tmp_path):
    rng = np.random.default_rng(0)
    n = 60
    boxes = np.stack([rng.uniform(1.4, 1.7, n), rng.uniform(1.5, 1.9, n), rng.uniform(3.5, 4.8, n),
                      rng.uniform(-12, 12, n), rng.uniform(1.5, 1.8, n), rng.uniform(4, 50, n),
                      rng.uniform(-np.pi, np.pi, n)], 1)
    rows = np.concatenate([_box_rows(f, b) for f, b in enumerate(boxes)])
    _write_dets(tmp_path / "0000.txt", rows)
    d = read_detections(tmp_path / "0000.txt", "0000", n)
    p = estimate_projection(d)
    assert p.estimated and p.residual_px < 0.01
    assert np.allclose(p.P2, P2, rtol=1e-4, atol=1e-4)
    assert (p.width, p.height) == (W, H)  # some boxes are clipped at the border
    given = estimate_projection(d, P2 * 1.0)
    assert not given.estimated and np.array_equal(given.P2, P2)


def test_bad_detection_files_are_input_errors(tmp_path):
    f = tmp_path / "0000.txt"
    f.write_text("0,2,1,2,3,4,5\n")
    with pytest.raises(InputError, match="0000.txt:1: expected 15"):
        read_detections(f, "0000", 10)
    _write_dets(f, _box_rows(12, [1.5, 1.6, 4.0, 0, 1.6, 10, 0]))
    with pytest.raises(InputError, match="outside the sequence's 10 frames"):
        read_detections(f, "0000", 10)
    with pytest.raises(InputError, match="no detection file"):
        read_detections(tmp_path / "0001.txt", "0001", 10)


def _label(frame, tid, cls, box, occ=0, trunc=0):
    return f"{frame} {tid} {cls} {trunc} {occ} 0 {' '.join(str(v) for v in box)} 1.5 1.6 4 0 1.6 10 0\n"


def test_kitti_2d_protocol_on_a_worked_case(tmp_path):
    """One car labelled in 3 frames, plus a van, an occluded car and a DontCare region.

    Result: the car found in all 3 frames, with its ID changing in frame 2; a box on the van, one on
    the occluded car, one inside the DontCare region and one 20 px tall (all four removed by the
    protocol); and one real false positive in frame 1. So TP 3, FP 1, FN 0, IDSW 1:
    MOTA = 1 - (0 + 1 + 1) / 3 = 1/3. IDF1: the car's 3 labels against result tracks 1 (2 boxes),
    3 (1) and 9 (1): IDTP 2, IDFN 1, IDFP 2, IDF1 = 4 / 7. HOTA (every IoU is 1): DetA = 3 / 4; the
    two TPs of track 1 have association IoU 2 / 3, the one of track 3 1 / 3, AssA = 5 / 9, so
    HOTA = sqrt(5 / 12) at every alpha.
    """
    from benchmarks.tracking.trackeval_kitti import evaluate_kitti_2d

    _trackeval()
    car, van, dc, occ = [100, 100, 200, 200], [300, 100, 400, 200], [500, 100, 600, 200], [700, 100, 800, 200]
    (tmp_path / "labels").mkdir()
    (tmp_path / "labels" / "0000.txt").write_text(
        _label(0, 0, "Car", car) + _label(0, 1, "Van", van) + _label(0, -1, "DontCare", dc)
        + _label(1, 0, "Car", car) + _label(1, 2, "Car", occ, occ=3) + _label(2, 0, "Car", car))
    (tmp_path / "res").mkdir()
    (tmp_path / "res" / "0000.txt").write_text(
        _label(0, 1, "Car", car) + _label(0, 5, "Car", van) + _label(0, 6, "Car", [510, 110, 590, 190])
        + _label(0, 7, "Car", [900, 100, 950, 120]) + _label(1, 1, "Car", car) + _label(1, 8, "Car", occ)
        + _label(1, 9, "Car", [900, 100, 1000, 200]) + _label(2, 3, "Car", car))
    s = evaluate_kitti_2d(tmp_path / "res", tmp_path / "labels", [("0000", 3)])
    assert (s.tp, s.fp, s.fn, s.idsw, s.num_gt_dets) == (3, 1, 0, 1, 3)
    assert s.mota == pytest.approx(1 / 3)
    assert s.idf1 == pytest.approx(4 / 7)
    assert s.deta == pytest.approx(3 / 4) and s.assa == pytest.approx(5 / 9)
    assert s.hota == pytest.approx(np.sqrt(5 / 12))
    with pytest.raises(InputError, match="no label file"):
        evaluate_kitti_2d(tmp_path / "res", tmp_path / "labels", [("0001", 3)])


def _scene(tmp_path, n=30, miss=(10,)):
    """Two cars over n frames, labelled exactly, detected with one miss of car 0 at ``miss``, plus a
    weak (score -1) one-frame false positive at frame 5."""
    labels, dets = [], []
    for f in range(n):
        cars = [[1.5, 1.6, 4.0, -3.0, 1.7, 10.0 + 0.5 * f, 0.0], [1.5, 1.7, 4.4, 4.0, 1.7, 25.0 - 0.3 * f, np.pi / 2]]
        r = _box_rows(f, cars)
        for i, row in enumerate(r):
            b = row[2:6]
            labels.append(f"{f} {i} Car 0 0 0 {b[0]:.4f} {b[1]:.4f} {b[2]:.4f} {b[3]:.4f} "
                          f"{row[7]} {row[8]} {row[9]} {row[10]} {row[11]} {row[12]} {row[13]}\n")
        dets += [row for i, row in enumerate(r) if not (i == 0 and f in miss)]
        if f == 5:
            fp = _box_rows(f, [1.5, 1.6, 4.0, 8.0, 1.7, 30.0, 0.0])[0]
            fp[6] = -1.0
            dets.append(fp)
    (tmp_path / "det").mkdir()
    (tmp_path / "lab").mkdir()
    _write_dets(tmp_path / "det" / "0003.txt", np.array(dets))
    (tmp_path / "lab" / "0003.txt").write_text("".join(labels))
    (tmp_path / "seqmap").write_text(f"0003 empty 000000 {n:06d}\n")


def test_eval_track_kitti_end_to_end(tmp_path, capsys):
    _trackeval()
    _scene(tmp_path)
    argv = ["eval", "track", "--kitti-detections", str(tmp_path / "det"), "--labels", str(tmp_path / "lab"),
            "--seqmap", str(tmp_path / "seqmap"), "--json", "--results", str(tmp_path / "res")]
    assert _main(argv) == 0
    rep = json.loads(capsys.readouterr().out)
    assert {"HOTA", "MOTA", "IDF1", "IDSW", "FP", "FN", "fps"} <= set(rep)
    # the missed frame is filled (a one-frame gap), the weak false positive never starts a track
    assert rep["MOTA"] == pytest.approx(1.0) and rep["IDF1"] == pytest.approx(1.0)
    assert (rep["IDSW"], rep["FP"], rep["FN"]) == (0, 0, 0)
    assert rep["HOTA"] > 0.9 and rep["fps"] > 0 and rep["p2_residual_px"] < 0.01
    res = (tmp_path / "res" / "0003.txt").read_text().splitlines()
    assert len(res) == 60 and len({ln.split()[1] for ln in res}) == 2
    # the default preset has no seqmap argument needed: every label file with its frame count
    assert _main(argv[:6] + ["--preset", "default"]) == 0
    assert "HOTA" in capsys.readouterr().out


def test_eval_track_kitti_side_by_side_with_ab3dmot(tmp_path, capsys):
    _trackeval()
    _scene(tmp_path, miss=())
    argv = ["eval", "track", "--kitti-detections", str(tmp_path / "det"), "--labels", str(tmp_path / "lab"),
            "--seqmap", str(tmp_path / "seqmap"), "--baseline", "ab3dmot", "--online", "--json"]
    assert _main(argv) == 0
    rep = json.loads(capsys.readouterr().out)
    names = [r["tracker"] for r in rep["table"]]
    assert names[0] == "permo kitti --online" and names[1] == "permo kitti" and names[2].startswith("AB3DMOT")
    assert rep["online"] and rep["MOTA"] == rep["table"][0]["mota"]
    online, batch, ab = rep["table"]
    # both cars in every frame: the batch output back-fills the frames before confirmation, the causal
    # one cannot (2 cars x 2 frames missed); AB3DMOT reports its first 3 frames unconfirmed
    assert batch["fn"] == 0 and online["fn"] == 4 and ab["fn"] == 0
    assert batch["kitti_3d"]["samota"] > 0.9 and all(r["idsw"] == 0 for r in rep["table"])
    # score 5 > 3.24 keeps AB3DMOT's tracks for the 2D protocol; the one-frame false positive never
    # reaches its 3 hits
    assert ab["tp"] == 60 and ab["fp"] == 0 and ab["kitti_3d"]["fp"] == 0
    assert _main(argv[:-1]) == 0
    out = capsys.readouterr().out
    assert "sAMOTA" in out and "AB3DMOT" in out


def test_eval_track_kitti_bad_input(tmp_path, capsys):
    _scene(tmp_path)
    base = ["eval", "track", "--kitti-detections", str(tmp_path / "det"), "--labels", str(tmp_path / "lab")]
    assert _main(base[:4]) == 2
    assert "give both" in capsys.readouterr().err
    assert _main(base + ["--synthetic"]) == 2
    assert _main(base + ["--preset", "nope"]) == 2
    assert "unknown preset" in capsys.readouterr().err
    (tmp_path / "seqmap2").write_text("0003 empty 000000 000010\n")  # detections run to frame 29
    assert _main(base + ["--seqmap", str(tmp_path / "seqmap2")]) == 2
    err = capsys.readouterr().err
    assert "outside the sequence's 10 frames" in err and err.count("\n") == 1
    assert _main(base + ["--seqmap", str(tmp_path / "nope")]) == 2
    capsys.readouterr()
    assert _main(["eval", "track", "--pred", "p.txt", "--gt", "g.txt", "--online"]) == 2
    assert "run a tracker" in capsys.readouterr().err


@pytest.mark.external
@pytest.mark.slow
def test_beats_ab3dmot_on_kitti_val(testdata, capsys):
    """Side by side on the same 9 sequences and detections: AB3DMOT with its published score threshold
    gives HOTA 0.751, MOTA 0.856, IDF1 0.891 (TrackEval KITTI 2D box) and sAMOTA 0.939 (its 3D
    protocol); the kitti preset must beat every one of them."""
    _trackeval()
    d = testdata / "kitti_tracking_val"
    assert _main(["eval", "track", "--kitti-detections", str(d / "detections_pointrcnn_car"),
                  "--labels", str(d / "label_02"), "--seqmap", str(d / "evaluate_tracking.seqmap.val"),
                  "--baseline", "ab3dmot", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["frames"] == 3252 and rep["gt_dets"] > 5000 and rep["p2_residual_px"] < 0.01
    ours, _, ab = rep["table"]
    assert ab["hota"] == pytest.approx(0.751, abs=0.002) and ab["mota"] == pytest.approx(0.856, abs=0.002)
    for k in ("hota", "mota", "idf1"):
        assert ours[k] > ab[k]
    assert ours["kitti_3d"]["samota"] > ab["kitti_3d"]["samota"]


def test_the_tracker_time_is_the_fastest_of_the_repeats_and_the_rows_the_first(tmp_path):
    from benchmarks.tracking.kitti_benchmark import load_sequences, run_sequences

    _scene(tmp_path)
    loaded = load_sequences(tmp_path / "det", [("0003", 30)])
    calls = []

    def track_fn(dets, proj):
        calls.append(dets.name)
        return [] if len(calls) > 1 else ["first"]  # what a later repeat returns must not count

    run = run_sequences(loaded, track_fn, tmp_path / "out", output_filter=lambda rows: [], timing_repeats=3)
    assert calls == ["0003"] * 3 and run.rows == {"0003": ["first"]} and run.frames == 30
    assert run.tracker_seconds >= 0.0 and run.tracker_wall_seconds >= 0.0
    with pytest.raises(ValueError, match="timing_repeats"):
        run_sequences(loaded, track_fn, tmp_path / "out", timing_repeats=0)
