"""export_scene: dispatch by suffix, no clobbering, atomic writes, and the `permo scene validate` command."""

import pytest

import scenes.export as export_mod
from core.errors import InputError
from permo_cli.main import permo_main
from scenes.export import export_scene


@pytest.mark.parametrize("name", ["s.usd", "s.usda", "s.usdc", "s.glb", "s.xosc"])
def test_each_format_writes_assets_then_the_scene(tmp_path, static_scene, name):
    paths = export_scene(static_scene, tmp_path / name)
    assert paths[-1] == tmp_path / name and paths[-1].stat().st_size > 0
    if name.endswith(".xosc"):  # its road comes before it, beside it
        assert paths[-2] == tmp_path / "s.xodr"
        paths = [*paths[:-2], paths[-1]]
    names = sorted(p.name for p in paths[:-1])
    assert names == sorted(["track_1.glb", "track_1.usd", "track_1_atlas.png", "track_2.glb", "track_2.usd",
                            "track_2_atlas.png", "track_3.glb", "track_3.usd"])
    assert all(p.parent == tmp_path / "s_assets" for p in paths[:-1])
    assert not list(tmp_path.rglob(".*part*"))  # no temporary files left


def test_kitti_text_needs_no_assets(tmp_path, static_scene):
    assert export_scene(static_scene, tmp_path / "t.txt") == [tmp_path / "t.txt"]
    assert not (tmp_path / "t_assets").exists()


def test_custom_assets_dir_is_referenced_relatively(tmp_path, static_scene):
    export_scene(static_scene, tmp_path / "out" / "s.usda", assets_dir=tmp_path / "shared_assets")
    text = (tmp_path / "out" / "s.usda").read_text()
    assert "@./../shared_assets/track_1.usd@" in text or "@../shared_assets/track_1.usd@" in text


def test_no_clobbering_without_overwrite(tmp_path, static_scene):
    out = tmp_path / "s.usda"
    export_scene(static_scene, out)
    before = {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}
    with pytest.raises(InputError, match="--overwrite"):
        export_scene(static_scene, out)
    (out).unlink()  # the scene is gone but its assets remain: still refused, before writing anything
    with pytest.raises(InputError, match="--overwrite"):
        export_scene(static_scene, out)
    assert not out.exists()
    export_scene(static_scene, out, overwrite=True)
    after = {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}
    assert set(after) == set(before)


def test_interrupted_export_leaves_no_scene(tmp_path, static_scene, monkeypatch):
    import scenes.usd_scene as us

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(us, "populate_stage", interrupted)
    with pytest.raises(KeyboardInterrupt):
        export_scene(static_scene, tmp_path / "s.usda", flatten=True)
    assert not (tmp_path / "s.usda").exists()
    assert not list(tmp_path.rglob(".*part*"))


def test_bad_requests_fail_cleanly(tmp_path, static_scene):
    with pytest.raises(InputError, match="unknown scene format"):
        export_scene(static_scene, tmp_path / "s.fbx")
    with pytest.raises(InputError, match="flatten"):
        export_scene(static_scene, tmp_path / "s.glb", flatten=True)
    assert list(tmp_path.iterdir()) == []


def test_permo_scene_validate(tmp_path, static_scene, capsys):
    files = [export_scene(static_scene, tmp_path / n)[-1] for n in ("a.usda", "b.glb", "c.xosc")]
    assert permo_main(["scene", "validate", *map(str, files[:2])]) == 0
    out = capsys.readouterr().out
    assert out.count("0 error(s)") == 2
    broken = tmp_path / "broken.usda"
    broken.write_text("#usda 1.0\ndef Xform \"W\" {}\n")
    assert permo_main(["scene", "validate", str(broken)]) == 1
    assert "MissingDefaultPrim" in capsys.readouterr().out
    assert permo_main(["scene", "validate", str(tmp_path / "missing.usd")]) == 2
    kitti = export_scene(static_scene, tmp_path / "t.txt")[-1]
    assert permo_main(["scene", "validate", str(files[2]), str(files[2].with_suffix(".xodr")), str(kitti)]) == 0
    kitti.write_text("0 1 Car 0\n")
    assert permo_main(["scene", "validate", str(kitti)]) == 1


def test_export_module_lists_formats():
    assert set(export_mod.SCENE_FORMATS) == {".usd", ".usda", ".usdc", ".glb", ".xosc", ".xodr", ".txt"}


def test_tracks_without_states_are_skipped(tmp_path, static_scene):
    from dataclasses import replace

    import numpy as np

    t = static_scene.tracks[0]
    empty = replace(t, track_id=99, frame_indices=np.zeros(0, np.int64), times_s=np.zeros(0),
                    translations=np.zeros((0, 3)), quaternions_xyzw=np.zeros((0, 4)), observed=np.zeros(0, bool))
    scene = replace(static_scene, tracks=(*static_scene.tracks, empty))
    paths = export_scene(scene, tmp_path / "s.usda")
    assert not any("track_99" in p.name for p in paths)
    assert "track_99" not in paths[-1].read_text()
