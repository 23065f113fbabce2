"""The bad-input table: every case of the 2026-12-25 probe that broke the promise (a traceback, a hang,
an input destroyed, or nonsense accepted and written), re-created with inputs generated here.

The promise, for each: exit status 2, one line on stderr (the project's own log lines aside), nothing
written and nothing changed, before any heavy work. A few cases have another expectation (a validation
report, or a run that must work) and say so. Fast cases run in-process; the ones that run a capture
(signals, concurrency, Ray) are marked slow.
"""

from __future__ import annotations

import os
import re
import sys
import threading
from pathlib import Path

import pytest

from tests import probe_inputs as files

REFUSED, REPORTS, WORKS = "refused", "reports errors", "works"
C = "--out s.usda --max-frames 2 --no-texture -q"
CONVERT = "--out c.usda --out c.glb --out c.xosc --out c.txt"
ED = "scene edit {CAP} --edits {IN}/edits/{name} --out e.usda --out e.glb"


def _cases() -> list[tuple[str, str, str, str | None]]:
    """(probe case id, command, expectation, what the case folder needs first)."""
    cases = [
        ("media.corrupt.png", "@capture {IN}/media/corrupt.png --intrinsics {CAL} --out s.usd --max-frames 2 --no-texture -q",
         REFUSED, None),
        ("media.perceive_corrupt_png", "perceive {IN}/media/corrupt.png --out r.json", REFUSED, None),
        ("full.media_float.tif", "@capture {IN}/media/float.tif --intrinsics {CAL} " + C, REFUSED, None),
        ("wide.detect_corrupt", "detect {IN}/media/corrupt.png --out d.png", REFUSED, None),
    ]
    for v in ("skew", "k20_nonzero", "k22_two", "k10_nonzero", "r0_not_rotation", "tx_huge"):
        cases.append((f"calib.kitti_{v}", f"@capture {{V}} --intrinsics {{IN}}/calib/{v}.txt " + C, REFUSED, None))
    cases += [
        ("calib.kitti_p2_twice", "probe {V} --intrinsics {IN}/calib/p2_twice.txt --json", REFUSED, None),
        ("calib.intr_dev_zero", "@capture {V} --intrinsics /dev/zero --out s.usd --max-frames 2 --no-texture -q",
         REFUSED, None),
        ("calib.intr_process_subst", "probe {V} --intrinsics {PIPE}", WORKS, "pipe"),
        ("calib.yaml_billion_laughs", "@capture {V} --intrinsics {IN}/calib/billion_laughs.yaml " + C, REFUSED, None),
    ]
    for v in ("K_k22_zero", "K_skew", "K_k22_two", "K_bottom_row"):
        cases.append((f"calib.json_{v}", f"@capture {{V}} --intrinsics {{IN}}/calib/{v}.json " + C, REFUSED, None))
    cases += [
        ("out.perceive_viz_unknown_ext", "perceive {KIMG} --intrinsics {CAL} --out r.json --viz v.xyz", REFUSED, None),
        ("out.perceive_viz_no_ext", "perceive {KIMG} --intrinsics {CAL} --out r.json --viz vnoext", REFUSED, None),
        ("batch.bad_fov", "batch {V} --out-dir bo --fov nan", REFUSED, None),
        ("batch.list_bad_intrinsics", "batch l.txt --out-dir bo --workers 1 --max-frames 2 --no-texture -q", REFUSED,
         "list_bad_intrinsics"),
    ]
    for e in ("move_nan", "move_inf", "move_neg_inf", "retime_inf_speed", "select_nan", "select_min_gt_max",
              "binary", "nested_flow_100k", "nested_indent_3k", "move_1e9_signed", "move_1e308_signed",
              "retime_huge_speed_signed", "insert_wp_far_signed", "insert_copy_nan", "retime_denormal"):
        cases.append((f"edit.{e}", ED.replace("{name}", f"{e}.yaml"), REFUSED, None))
    for e in ("nested_100k", "json_nan"):
        cases.append((f"edit.{e}.json", f"scene edit {{CAP}} --edits {{IN}}/edits/{e}.json --out e.usda", REFUSED, None))
    for e in ("bomb_in_field", "bomb_item", "bomb_track"):
        cases.append((f"edit.yaml_{e}", f"scene edit {{CAP}} --edits {{IN}}/edits/{e}.yaml --out e.usda", REFUSED, None))
    ok = "scene edit {CAP} --edits {IN}/edits/ok_remove.yaml"
    cases += [
        ("edit.latin1", ED.replace("{name}", "latin1.yaml") + " -q", REFUSED, None),
        ("edit.out_same_twice_capture", ok + " --out e.permo.json --out e.permo.json", REFUSED, None),
        ("edit.rerun_proc", ok + " --out e.usda --rerun save:/proc/x.rrd", REFUSED, None),
        ("edit.rerun_ro", ok + " --out e.usda --rerun save:ro/x.rrd", REFUSED, "read_only"),
        ("edit.rerun_existing", ok + " --out e.usda --rerun save:x.rrd", REFUSED, "x.rrd"),
        ("edit.rerun_eq_out", ok + " --out e.usda --rerun save:e.usda", REFUSED, None),
        ("edit.rerun_eq_edits", "scene edit {CAP} --edits ed.yaml --out e.usda --rerun save:ed.yaml --overwrite",
         REFUSED, "ed.yaml"),
        ("edit.out_eq_edits", "scene edit {CAP} --edits ed.permo.json --out ed.permo.json --overwrite", REFUSED,
         "ed.permo.json"),
    ]
    for v in ("fps_nan", "fps_inf", "fps_huge", "tracks_dict", "pose_nan", "pose_inf", "pose_1e308", "pose_1e30",
              "quat_zero", "quat_nan", "frames_negative", "T_nan", "T_not_rigid", "cam_frames_decreasing",
              "dims_negative", "dims_nan", "shape_nan_no_usd", "shape_huge_no_usd", "asset_usd_garbage",
              "asset_usd_scene", "conf_nan", "times_nan", "ground_nan", "ground_huge", "observed_str",
              "nested_100k", "nested_obj_100k"):
        cases.append((f"cap.{v}", f"scene convert {{BASE}}/t_{v}.permo.json " + CONVERT, REFUSED, None))
    for v in ("track_id_neg", "track_id_huge"):
        cases.append((f"cap.{v}", f"scene convert {{BASE}}/t_{v}.permo.json {CONVERT} -q", REFUSED, None))
    cases += [
        ("cap.edit_pose_nan", "scene edit {BASE}/t_pose_nan.permo.json --edits {IN}/edits/ok_move.yaml --out e.usda",
         REFUSED, None),
        ("cap.convert_garbage_usd", "scene convert {BASE}/garbage.usd --out c.glb", REFUSED, None),
        ("cap.convert_same_capture_twice", "scene convert {CAP} --out c.permo.json --out c.permo.json", REFUSED, None),
        ("wide.validate_garbage", "scene validate {BASE}/garbage.usd {IN}/clip.mp4 x.glb x.xosc x.txt", REPORTS,
         "garbage_files"),
        ("wide.render_over_out_eq_video", ("scene render-over v.mp4 {CAP} --edits {IN}/edits/ok_remove.yaml --out v.mp4 "
         "--overwrite"), REFUSED, "v.mp4"),
        ("wide.render_over_frames_dir_eq_input", ("scene render-over fr {CAP} --edits {IN}/edits/ok_remove.yaml "
         "--out r.mp4 --frames-dir fr --overwrite"), REFUSED, "fr"),
        ("wide.preview_pose_1e308", "scene preview {BASE}/t_pose_1e308.permo.json --video {IN}/clip.mp4 --out p.mp4",
         REFUSED, None),
        ("wide.validate_nan_glb", "scene validate e.glb", REPORTS, "nan_glb"),
        ("full.report_eq_weights", ("@capture {V} --intrinsics {CAL} --weights w.pt --out s.usd --report w.pt "
         "--overwrite --max-frames 2 --no-texture -q"), REFUSED, "w.pt"),
        ("full.rerun_eq_weights", ("@capture {V} --intrinsics {CAL} --weights w.pt --out s.usd --rerun save:w.pt "
         "--overwrite --max-frames 2 --no-texture -q"), REFUSED, "w.pt"),
    ]
    return cases


CASES = _cases()
SLOW_CASES = ["batch.ray_tmpdir_43_chars", "sig.kill_export_rerun", "conc.same_out_repeat7"]
"""The probe's cases that run whole captures: tests/test_probe_table_slow.py."""


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """Every crafted input, made once (the capture is the exporters' three-track test scene)."""
    sys.path.insert(0, str(Path(__file__).parent / "scenes"))
    from export_fixtures import demo_scene

    root = tmp_path_factory.mktemp("inputs")
    files.write_media(root)
    files.write_calibs(root)
    files.write_edits(root)
    files.write_captures(root, demo_scene(n_frames=16))
    return root


def _prepare(need: str | None, d: Path, root: Path) -> list[threading.Thread]:
    """What a case's folder needs before it runs; threads to join after (a pipe's writer)."""
    import shutil

    if need is None:
        return []
    if need == "pipe":
        fifo = d / "calib.pipe"
        os.mkfifo(fifo)

        def write():
            with open(fifo, "w") as f:
                f.write((root / "calib.txt").read_text())
        def unblock():
            """A reader that opens the pipe a second time would wait forever: give it an end of file."""
            try:
                os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))
            except OSError:
                pass  # no reader waiting

        t = threading.Thread(target=write, daemon=True)
        t.start()
        watchdog = threading.Timer(30.0, unblock)
        watchdog.daemon = True
        watchdog.start()
        return [t]
    if need == "list_bad_intrinsics":
        (d / "bad.txt").write_text(files._p2_with({0: "nan"}))
        (d / "l.txt").write_text(f"{root / 'clip.mp4'} {d / 'bad.txt'}\n")
    elif need == "read_only":
        if os.geteuid() == 0:
            pytest.skip("root writes into read-only folders (the probe used a read-only mount)")
        (d / "ro").mkdir()
        os.chmod(d / "ro", 0o555)
    elif need == "x.rrd":
        (d / "x.rrd").write_text("keep\n")
    elif need == "ed.yaml":
        shutil.copy(root / "edits" / "ok_remove.yaml", d / "ed.yaml")
    elif need == "ed.permo.json":
        (d / "ed.permo.json").write_text('[{"op": "remove", "track": 3}]\n')
    elif need == "garbage_files":
        (d / "x.glb").write_bytes(os.urandom(3000))
        (d / "x.xosc").write_text("<xml\n")
        (d / "x.txt").write_text("garbage line\n")
    elif need == "v.mp4":
        shutil.copy(root / "clip.mp4", d / "v.mp4")
    elif need == "fr":
        (d / "fr").mkdir()
        for i in range(3):
            shutil.copy(root / "image.png", d / "fr" / f"{i:06d}.png")
    elif need == "nan_glb":
        from scenes.capture_file import read_scene_file
        from scenes.export import export_scene

        export_scene(read_scene_file(root / "base" / "scene.permo.json"), d / "ok.glb")
        files.nan_glb(d / "ok.glb", d / "e.glb")
        (d / "ok.glb").unlink()
    elif need == "w.pt":
        (d / "w.pt").write_bytes(b"weights that must survive\n")
    return []


def snapshot(*folders: Path) -> dict[str, tuple[int, int]]:
    out = {}
    for base in folders:
        for p in base.rglob("*"):
            st = p.lstat()
            out[str(p)] = (st.st_size, st.st_mtime_ns if p.is_file() else 0)
    return out


def run_in_process(argv: list[str]) -> int:
    """``permo ARGV`` (``permo-capture`` where ARGV starts with @capture) through its entry point."""
    import logging

    from permo_cli.main import capture_main, permo_main

    # The project's logger keeps the stderr it first saw; pytest gives each test a new one.
    for h in list(logging.getLogger("permo").handlers):
        logging.getLogger("permo").removeHandler(h)
    try:
        if argv[0] == "@capture":
            return capture_main(argv[1:])
        return permo_main(argv)
    except SystemExit as e:  # argparse
        return int(e.code or 0)


LOG_LINE = re.compile(r"^[IWD] ")
"""The project's own log lines (``I message``), which may come before the error line."""


@pytest.mark.parametrize("case_id, command, expect, need", CASES, ids=[c[0] for c in CASES])
def test_bad_input_case(case_id, command, expect, need, inputs, tmp_path, monkeypatch, capfd):
    d = tmp_path / "run"
    d.mkdir()
    threads = _prepare(need, d, inputs)
    names = {"IN": inputs, "V": inputs / "clip.mp4", "CAL": inputs / "calib.txt", "KIMG": inputs / "image.png",
             "BASE": inputs / "base", "CAP": inputs / "base" / "scene.permo.json", "PIPE": d / "calib.pipe"}
    argv = command.format(**{k: str(v) for k, v in names.items()}).split()
    monkeypatch.chdir(d)
    before = snapshot(d, inputs)
    capfd.readouterr()
    rc = run_in_process(argv)
    out, err = capfd.readouterr()
    for t in threads:
        t.join(timeout=10)
    lines = [ln for ln in err.splitlines() if ln.strip() and not LOG_LINE.match(ln)]
    assert "Traceback" not in err, err
    print(f"{case_id}: exit {rc}: {lines[-1] if lines else ''}")  # shown with -rP: the wording of each refusal
    if expect == REFUSED:
        assert rc == 2, f"exit {rc}; stderr: {err}"
        assert len(lines) == 1 and ": error: " in lines[0], err
        assert snapshot(d, inputs) == before, "the refused command wrote or changed files"
    elif expect == REPORTS:  # a validator: its verdict on files that are not valid scenes, no traceback
        assert rc in (1, 2) and "error" in out + err, out + err
        assert need != "nan_glb" or "NonFiniteValue" in out, out
        assert snapshot(d, inputs) == before
    else:
        assert rc == 0, err
