"""The crafted inputs of the bad-input table (tests/test_probe_table.py), every one generated here: a
KITTI-sized clip and calib with their broken variants, broken JSON/YAML intrinsics, media that cannot
be decoded, a small capture (tracks 1, 2 and 3, with assets) with tampered copies, and broken edit files.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

import cv2
import numpy as np

W, H = 1242, 375
"""The KITTI image size the calib files are for."""
P2 = [721.5377, 0.0, 609.5593, 44.85728, 0.0, 721.5377, 172.854, 0.2163791, 0.0, 0.0, 1.0, 0.002745884]
NAN, INF = float("nan"), float("inf")


def calib_text(p2: list[str] | None = None, r0: str = "1 0 0 0 1 0 0 0 1", extra: str = "") -> str:
    row = " ".join(p2 if p2 is not None else [f"{v:.12e}" for v in P2])
    return (f"P0: {' '.join(f'{v:.6e}' for v in P2[:3] + [0.0] + P2[4:7] + [0.0] + P2[8:11] + [0.0])}\n"
            f"P1: {' '.join(f'{v:.6e}' for v in P2)}\nP2: {row}\nP3: {' '.join(f'{v:.6e}' for v in P2)}\n"
            f"R0_rect: {r0}\nTr_velo_to_cam: 0 -1 0 0 0 0 -1 0 1 0 0 0\n{extra}")


def _p2_with(changes: dict[int, str]) -> str:
    vals = [f"{v:.12e}" for v in P2]
    for i, v in changes.items():
        vals[i] = v
    return calib_text(vals)


def write_media(root: Path) -> None:
    """The clip ``clip.mp4`` (8 frames, W x H) and its calib ``calib.txt``; ``image.png`` (one frame),
    ``media/corrupt.png`` (its first 3000 bytes) and ``media/float.tif`` (32-bit float channels)."""
    rng = np.random.default_rng(0)
    frames = [cv2.GaussianBlur(rng.integers(0, 255, (H, W, 3), dtype=np.uint8), (9, 9), 3) for _ in range(8)]
    vw = cv2.VideoWriter(str(root / "clip.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, (W, H))
    for f in frames:
        vw.write(f)
    vw.release()
    (root / "calib.txt").write_text(calib_text())
    cv2.imwrite(str(root / "image.png"), frames[0])
    (root / "media").mkdir()
    (root / "media" / "corrupt.png").write_bytes((root / "image.png").read_bytes()[:3000])
    cv2.imwrite(str(root / "media" / "float.tif"), frames[0].astype(np.float32) / 255.0)


K_OK = [[721.5377, 0, 609.5593], [0, 721.5377, 172.854], [0, 0, 1]]


def write_calibs(root: Path) -> None:
    """Broken KITTI calib files and JSON/YAML intrinsics under ``calib/``."""
    c = root / "calib"
    c.mkdir()
    for name, change in {"skew": {1: "300"}, "k20_nonzero": {8: "0.5"}, "k22_two": {10: "2"},
                         "k10_nonzero": {4: "100"}, "tx_huge": {3: "1e300"}}.items():
        (c / f"{name}.txt").write_text(_p2_with(change))
    (c / "r0_not_rotation.txt").write_text(calib_text(r0=" ".join(["5"] * 9)))
    (c / "p2_twice.txt").write_text(calib_text(extra="P2: " + " ".join(f"{v * (2 if i == 0 else 1):.6e}"
                                                                        for i, v in enumerate(P2)) + "\n"))
    for name, K in {"K_k22_zero": [K_OK[0], K_OK[1], [0, 0, 0]], "K_k22_two": [K_OK[0], K_OK[1], [0, 0, 2]],
                    "K_skew": [[721.5377, 300, 609.5593], K_OK[1], K_OK[2]],
                    "K_bottom_row": [K_OK[0], K_OK[1], [0.3, 0.2, 1]]}.items():
        (c / f"{name}.json").write_text(json.dumps({"K": K, "width": W, "height": H}))
    laughs = ['a0: &a0 ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    laughs += [f"a{i}: &a{i} [" + ",".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, 10)]
    (c / "billion_laughs.yaml").write_text("\n".join(laughs) + "\nfx: 721.5\nfy: 721.5\ncx: 609\ncy: 172\n"
                                           f"width: {W}\nheight: {H}\n")


def _bomb() -> str:
    anchors = ['&a0 ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    anchors += [f"&a{i} [" + ",".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, 10)]
    return "[" + ", ".join(anchors) + "]"


EDITS = {
    "ok_move": "- {op: move, track: 2, lateral_m: 3.5}\n",
    "ok_remove": "- {op: remove, track: 3}\n",
    "move_nan": "- {op: move, track: 1, lateral_m: .nan}\n",
    "move_inf": "- {op: move, track: 1, lateral_m: .inf}\n",
    "move_neg_inf": "- {op: move, track: 1, longitudinal_m: -.inf}\n",
    "retime_inf_speed": "- {op: retime, track: 1, speed_scale: .inf}\n",
    "select_nan": "- {op: remove, select: {max_distance_m: .nan}}\n",
    "select_min_gt_max": "- {op: keep_only, select: {min_distance_m: 50, max_distance_m: 10}}\n",
    "nested_flow_100k": "- " + "[" * 100_000 + "]" * 100_000 + "\n",
    "nested_indent_3k": "".join("  " * i + f"- k{i}:\n" for i in range(3000)) + "  " * 3000 + "- 1\n",
    # YAML 1.1 reads 1.0e9 as a string: the sign makes these numbers.
    "move_1e9_signed": "- {op: move, track: 1, lateral_m: 1.0e+9}\n",
    "move_1e308_signed": "- {op: move, track: 1, longitudinal_m: 1.0e+308}\n",
    "retime_huge_speed_signed": "- {op: retime, track: 1, speed_scale: 1.0e+9}\n",
    "insert_wp_far_signed": "- {op: insert, type: suv, waypoints: [[0, 1.0e+308, -3.5, 0], [0.7, 1.0e+308, -3.5, 0]]}\n",
    "insert_copy_nan": "- {op: insert, copy_of: 1, lateral_m: .nan}\n",
    "retime_denormal": "- {op: retime, track: 1, speed_scale: 1.0e-310}\n",
    "bomb_in_field": "- {op: move, track: 1, lateral_m: " + _bomb() + "}\n",
    "bomb_item": "- " + _bomb() + "\n",
    "bomb_track": "- {op: remove, track: " + _bomb() + "}\n",
}


def write_edits(root: Path) -> None:
    e = root / "edits"
    e.mkdir()
    for name, text in EDITS.items():
        (e / f"{name}.yaml").write_text(text)
    (e / "binary.yaml").write_bytes(bytes(range(128, 256)) * 4)
    (e / "latin1.yaml").write_bytes("- {op: remove, track: 3}  # caf\xe9\n".encode("latin-1"))
    (e / "nested_100k.json").write_text("[" * 100_000 + "]" * 100_000)
    (e / "json_nan.json").write_text('[{"op": "move", "track": 1, "lateral_m": NaN}]')


def _set(path: list, v):
    def f(d):
        o = d
        for k in path[:-1]:
            o = o[k]
        o[path[-1]] = v
    return f


def _track0(**kw):
    def f(d):
        n = len(d["tracks"][0]["frames"])
        d["tracks"][0].update({k: v(n) if callable(v) else v for k, v in kw.items()})
    return f


TAMPERED = {
    "fps_nan": _set(["fps"], NAN), "fps_inf": _set(["fps"], INF), "fps_huge": _set(["fps"], 1e308),
    "tracks_dict": _set(["tracks"], {}),
    "pose_nan": _set(["tracks", 0, "translations", 0, 0], NAN),
    "pose_inf": _set(["tracks", 0, "translations", 0, 1], INF),
    "pose_1e308": _track0(translations=lambda n: [[1e308, 1e308, 1e308]] * n),
    "pose_1e30": _track0(translations=lambda n: [[1e30, 0.0, 0.0]] * n),
    "quat_zero": _track0(quaternions_xyzw=lambda n: [[0.0, 0.0, 0.0, 0.0]] * n),
    "quat_nan": _set(["tracks", 0, "quaternions_xyzw", 0, 3], NAN),
    "frames_negative": lambda d: d["tracks"][0].update(frames=[f - 100 for f in d["tracks"][0]["frames"]]),
    "T_nan": _set(["camera", "T_world_from_cam", 0, 3], NAN),
    "T_not_rigid": lambda d: d["camera"].update(T_world_from_cam=[[5.0] * 16] * len(d["camera"]["frames"])),
    "cam_frames_decreasing": lambda d: d["camera"].update(frames=list(reversed(d["camera"]["frames"]))),
    "dims_negative": _set(["tracks", 0, "dimensions_lwh"], [-4.0, -1.8, -1.5]),
    "dims_nan": _set(["tracks", 0, "dimensions_lwh"], [NAN, 1.8, 1.5]),
    "shape_nan_no_usd": lambda d: (d["tracks"][0].update(shape_coeffs=[NAN] * 11),
                                   d["tracks"][0]["assets"].update(usd="missing.usd")),
    "shape_huge_no_usd": lambda d: (d["tracks"][0].update(shape_coeffs=[1e30] * 11),
                                    d["tracks"][0]["assets"].update(usd="missing.usd")),
    "asset_usd_garbage": lambda d: d["tracks"][0]["assets"].update(usd="garbage.usd"),
    "asset_usd_scene": lambda d: d["tracks"][0]["assets"].update(usd="usd/scene.usda"),
    "conf_nan": _set(["tracks", 0, "confidence"], NAN),
    "times_nan": _set(["tracks", 0, "times_s", 0], NAN),
    "ground_nan": _set(["ground_z"], NAN), "ground_huge": _set(["ground_z"], 1e308),
    "observed_str": _track0(observed=lambda n: ["yes"] * n),
    "track_id_neg": _set(["tracks", 0, "track_id"], -1),
    "track_id_huge": _set(["tracks", 0, "track_id"], 10 ** 30),
}
RAW_CAPTURES = {"nested_100k": "[" * 100_000 + "]" * 100_000,
                "nested_obj_100k": '{"a":' * 100_000 + "1" + "}" * 100_000}


def write_captures(root: Path, scene) -> None:
    """``base/scene.permo.json`` with its assets, the same scene as ``base/scene.usda``, a ``garbage.usd``
    and one tampered copy ``base/t_NAME.permo.json`` per entry of TAMPERED and RAW_CAPTURES."""
    from scenes.capture_file import write_capture_file
    from scenes.export import export_scene

    base = root / "base"
    write_capture_file(base / "scene.permo.json", scene, base / "scene_assets", write_assets=True)
    export_scene(scene, base / "usd" / "scene.usda")
    (base / "garbage.usd").write_text("this is not a usd file\n")
    cap0 = json.loads((base / "scene.permo.json").read_text())
    for name, mutate in TAMPERED.items():
        d = copy.deepcopy(cap0)
        mutate(d)
        (base / f"t_{name}.permo.json").write_text(json.dumps(d))  # NaN as JSON's non-standard literal
    for name, raw in RAW_CAPTURES.items():
        (base / f"t_{name}.permo.json").write_text(raw)


def nan_glb(src: Path, dst: Path) -> None:
    """A copy of a .glb whose first float accessor's first value is NaN."""
    import struct

    from assets_out.gltf_builder import read_glb

    data = bytearray(src.read_bytes())
    doc, _binary = read_glb(bytes(data))
    acc = next(a for a in doc["accessors"] if a["componentType"] == 5126)
    view = doc["bufferViews"][acc["bufferView"]]
    # The BIN chunk starts after the 12-byte header, the JSON chunk (8-byte chunk header + payload) and
    # its own 8-byte chunk header.
    json_len = struct.unpack_from("<I", data, 12)[0]
    start = 12 + 8 + json_len + 8 + view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    data[start:start + 4] = struct.pack("<f", NAN)
    dst.write_bytes(bytes(data))
