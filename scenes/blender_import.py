"""Import a permo-capture scene (USD or glTF) into Blender, optionally in a new environment, and render.

Runs three ways (the file needs only bpy and the standard library, so Blender's own Python can run it)::

    blender --background --python scenes/blender_import.py -- scene.usd --environment --render out.png
    python scenes/blender_import.py scene.glb --environment --render-animation frames/   # bpy module
    python -m scenes.blender_import scene.usda --dump-json poses.json --frames 3 12

What it does, in order:

1. Starts from an empty factory scene and imports the file (``.usd/.usda/.usdc`` with Blender's USD
   importer, ``.glb/.gltf`` with its glTF importer). USD animation arrives as TRANSFORM_CACHE
   constraints that map Blender frame f to USD time code f (= source frame index); glTF keyframes
   arrive at frame = time x fps, so the scene fps is set from the file before importing (USD layer
   metadata read through pxr, which Blender bundles; glTF ``asset.extras``), which puts glTF keys on
   the same frames. Vehicles keep their names (``track_N``), in either format. USD visibility is
   keyed onto hide_render/hide_viewport (Blender's USD importer drops animated visibility).
2. ``--environment`` hides the captured ground and adds a new world: a large asphalt ground plane at
   the captured ground height, a physical sky and a sun.
3. ``--render PNG`` renders one frame (``--frame``), ``--render-animation DIR`` every frame of the
   clip, with the captured camera at the captured aspect ratio (``--resolution`` width wins).
4. ``--dump-json`` writes the object names, types and each vehicle's world matrix at ``--frames``
   (what the tests compare with the USD values); ``--save-blend`` keeps the .blend.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import struct
import sys
from pathlib import Path

# Dropped from what ``import bpy`` prints: bpy 5.0.1 is built against NumPy 1.x and, beside NumPy 2,
# NumPy's shim prints "A module that was compiled using NumPy 1.x cannot be run in NumPy 2..." with a
# traceback ending "ImportError: numpy.core.multiarray failed to import"; bpy then works (its own
# NumPy bindings are not used here). A headless machine adds "Unable to initialise audio".
_NUMPY1_START = "A module that was compiled using NumPy 1.x"
_NUMPY1_END = "numpy.core.multiarray failed to import"
_HARMLESS_LINES = ("Unable to initialise audio",)


def filter_bpy_import_noise(text: str) -> str:
    """``text`` (what importing bpy printed on stderr) without the harmless NumPy-1.x message block and
    audio line; anything else is kept, so a real problem still shows."""
    start = text.find(_NUMPY1_START)
    end = text.rfind(_NUMPY1_END)
    if start >= 0 and end > start:
        text = text[:text.rfind("\n", 0, start) + 1] + text[text.find("\n", end) + 1 if "\n" in text[end:] else len(text):]
    lines = [line for line in text.splitlines(keepends=True) if line.strip() not in _HARMLESS_LINES]
    return "".join(lines).lstrip("\n")


def _import_bpy_quietly():
    """``import bpy`` with its harmless noise filtered out, at the file-descriptor level (part of it is
    printed by C code: the audio line on stdout, buffered by C stdio, hence the fflush)."""
    import ctypes
    import os
    import tempfile

    if "bpy" in sys.modules:  # inside Blender: already there, nothing is printed
        return sys.modules["bpy"]
    libc = ctypes.CDLL(None)
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        tmps, saved = {1: out, 2: err}, {}
        for stream in (sys.stdout, sys.stderr):
            stream.flush()
        for fd, tmp in tmps.items():
            saved[fd] = os.dup(fd)
            os.dup2(tmp.fileno(), fd)
        try:
            import bpy as module
        finally:
            for stream in (sys.stdout, sys.stderr):
                stream.flush()
            libc.fflush(None)
            for fd, tmp in tmps.items():
                os.dup2(saved[fd], fd)
                os.close(saved[fd])
                tmp.seek(0)
                rest = filter_bpy_import_noise(tmp.read().decode("utf-8", "replace"))
                if rest:
                    stream = sys.stdout if fd == 1 else sys.stderr
                    stream.write(rest)
                    stream.flush()
    return module


bpy = _import_bpy_quietly()

USD_SUFFIXES = (".usd", ".usda", ".usdc", ".usdz")
GLTF_SUFFIXES = (".glb", ".gltf")
VEHICLE_NAME = re.compile(r"^track_\d+$")


# ------------------------------------------------------------------------------------------------
# Reading the clip timing without pxr (Blender's Python may not have usd-core)
# ------------------------------------------------------------------------------------------------

def _usd_layer_timing(path: Path) -> tuple[float | None, int | None, int | None] | None:
    """Timing from the root layer's metadata through pxr (Blender bundles it; so does usd-core)."""
    try:
        from pxr import Sdf
    except ImportError:
        return None
    layer = Sdf.Layer.OpenAsAnonymous(str(path), metadataOnly=True)
    if layer is None:
        return None
    fps = layer.timeCodesPerSecond if layer.HasTimeCodesPerSecond() else None
    start = int(layer.startTimeCode) if layer.HasStartTimeCode() else None
    end = int(layer.endTimeCode) if layer.HasEndTimeCode() else None
    return fps, start, end


def scene_timing(path: Path) -> tuple[float | None, int | None, int | None]:
    """(fps, first frame, last frame) stored in the file, or None where it cannot be read.

    USD: the root layer's metadata (through pxr, or a text scan of a .usda without it); .glb:
    ``asset.extras.permo`` in the JSON chunk.
    """
    suffix = path.suffix.lower()
    if suffix in (".usd", ".usda", ".usdc"):
        timing = _usd_layer_timing(path)
        if timing is not None:
            return timing
    if suffix == ".usda":
        head = path.read_text(encoding="utf-8", errors="replace")[:20000]
        num = r"\s*=\s*([-+0-9.eE]+)"
        fps = re.search("timeCodesPerSecond" + num, head)
        start = re.search("startTimeCode" + num, head)
        end = re.search("endTimeCode" + num, head)
        return (float(fps.group(1)) if fps else None, int(float(start.group(1))) if start else None,
                int(float(end.group(1))) if end else None)
    if suffix == ".glb":
        data = path.read_bytes()
        (json_len,) = struct.unpack_from("<I", data, 12)
        doc = json.loads(data[20:20 + json_len].decode("utf-8"))
        permo = doc.get("asset", {}).get("extras", {}).get("permo", {})
        rng = permo.get("frame_range") or [None, None]
        return permo.get("fps"), rng[0], rng[1]
    return None, None, None


def set_fps(scene, fps: float) -> None:
    """Blender stores fps as an integer and a divisor (29.97 = 30 / 1.001)."""
    scene.render.fps = max(1, round(fps))
    scene.render.fps_base = scene.render.fps / float(fps)


# ------------------------------------------------------------------------------------------------
# Import
# ------------------------------------------------------------------------------------------------

def import_scene(path: str | Path, fps: float | None = None):
    """Reset Blender to an empty scene, import ``path`` and return the scene."""
    path = Path(path).resolve()
    if not path.is_file():
        raise SystemExit(f"blender_import: {path}: no such file")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    file_fps, start, end = scene_timing(path)
    if fps or file_fps:
        set_fps(scene, fps or file_fps)  # before the glTF import: it turns seconds into frames with it
    suffix = path.suffix.lower()
    if suffix in USD_SUFFIXES:
        result = bpy.ops.wm.usd_import(filepath=str(path), set_frame_range=True)
    elif suffix in GLTF_SUFFIXES:
        result = bpy.ops.import_scene.gltf(filepath=str(path))
    else:
        raise SystemExit(f"blender_import: {path}: not a USD or glTF file")
    if "FINISHED" not in result:
        raise SystemExit(f"blender_import: importing {path} failed: {result}")
    if start is not None and end is not None:
        scene.frame_start, scene.frame_end = int(start), int(end)
    cams = [o for o in scene.objects if o.type == "CAMERA"]
    if cams:
        scene.camera = cams[0]
        scene["permo_aspect"] = camera_aspect(path, cams[0])
    if suffix in USD_SUFFIXES:
        apply_usd_visibility(scene, path)
    return scene


def apply_usd_visibility(scene, path: Path) -> int:
    """Key each vehicle's animated USD visibility as hide_render/hide_viewport (the USD importer
    ignores animated visibility; glTF hides vehicles by a scale of 0 instead). Needs pxr, which
    Blender bundles; returns the number of vehicles keyed (0 without pxr)."""
    try:
        from pxr import Usd, UsdGeom
    except ImportError:
        return 0
    stage = Usd.Stage.Open(str(path))
    keyed = 0
    for prim in stage.Traverse():
        obj = scene.objects.get(prim.GetName()) if VEHICLE_NAME.match(prim.GetName()) else None
        attr = UsdGeom.Imageable(prim).GetVisibilityAttr() if obj is not None else None
        if attr is None or attr.GetNumTimeSamples() == 0:
            continue
        for t in attr.GetTimeSamples():
            hidden = attr.Get(t) == UsdGeom.Tokens.invisible
            for o in (obj, *obj.children_recursive):
                o.hide_render = o.hide_viewport = hidden
                o.keyframe_insert("hide_render", frame=t)
                o.keyframe_insert("hide_viewport", frame=t)
        keyed += 1
    return keyed


def camera_aspect(path: Path, cam) -> float:
    """Width / height of the captured image: the glTF camera's aspectRatio, or the film back of a
    USD camera (which Blender imports with both sensor sizes and a horizontal fit)."""
    if path.suffix.lower() == ".glb":
        data = path.read_bytes()
        (json_len,) = struct.unpack_from("<I", data, 12)
        doc = json.loads(data[20:20 + json_len].decode("utf-8"))
        cams = doc.get("cameras") or [{}]
        aspect = cams[0].get("perspective", {}).get("aspectRatio")
        if aspect:
            return float(aspect)
    if cam.data.sensor_fit == "HORIZONTAL" and cam.data.sensor_height > 0:
        return cam.data.sensor_width / cam.data.sensor_height
    return 16 / 9


def vehicle_objects(scene) -> list:
    """The top object of each vehicle (named ``track_N``), sorted by name."""
    return sorted((o for o in scene.objects if VEHICLE_NAME.match(o.name)), key=lambda o: o.name)


# ------------------------------------------------------------------------------------------------
# A new environment
# ------------------------------------------------------------------------------------------------

def _captured_ground(scene):
    return next((o for o in scene.objects if o.name.split(".")[0].lower() == "ground" and o.type == "MESH"), None)


def _asphalt_material():
    mat = bpy.data.materials.new("permo_asphalt")
    mat.use_nodes = True
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    bsdf = nodes.get("Principled BSDF")
    noise = nodes.new("ShaderNodeTexNoise")
    noise.inputs["Scale"].default_value = 40.0
    ramp = nodes.new("ShaderNodeValToRGB")
    ramp.color_ramp.elements[0].color = (0.012, 0.012, 0.013, 1.0)
    ramp.color_ramp.elements[1].color = (0.045, 0.045, 0.048, 1.0)
    links.new(noise.outputs["Fac"], ramp.inputs["Fac"])
    links.new(ramp.outputs["Color"], bsdf.inputs["Base Color"])
    bsdf.inputs["Roughness"].default_value = 0.95
    # A low specular level: seen at grazing angles from a dashcam, a default dielectric mirrors the sky.
    for name in ("Specular IOR Level", "Specular"):
        if name in bsdf.inputs:
            bsdf.inputs[name].default_value = 0.05
            break
    return mat


def _sky_world(sun_elevation_deg: float, sun_azimuth_deg: float):
    world = bpy.data.worlds.new("permo_sky")
    world.use_nodes = True
    nodes, links = world.node_tree.nodes, world.node_tree.links
    background = nodes.get("Background")
    sky = nodes.new("ShaderNodeTexSky")
    for sky_type in ("MULTIPLE_SCATTERING", "SINGLE_SCATTERING", "NISHITA", "HOSEK_WILKIE"):
        try:  # the sky models were renamed across Blender versions
            sky.sky_type = sky_type
            break
        except TypeError:
            continue
    if hasattr(sky, "sun_elevation"):
        sky.sun_elevation = math.radians(sun_elevation_deg)
        sky.sun_rotation = math.radians(sun_azimuth_deg)
    links.new(sky.outputs["Color"], background.inputs["Color"])
    background.inputs["Strength"].default_value = 0.35
    return world


def add_environment(scene, ground_size_m: float = 400.0, sun_elevation_deg: float = 35.0,
                    sun_azimuth_deg: float = 150.0) -> None:
    """Hide the captured ground and add an asphalt ground, a physical sky and a matching sun."""
    ground_z = 0.0
    old = _captured_ground(scene)
    if old is not None:
        ground_z = min((old.matrix_world @ v.co).z for v in old.data.vertices) if old.data.vertices else 0.0
        old.hide_render = True
        old.hide_viewport = True
    bpy.ops.mesh.primitive_plane_add(size=ground_size_m, location=(0.0, 0.0, ground_z - 0.002))
    plane = bpy.context.active_object
    plane.name = "permo_ground"
    plane.data.materials.append(_asphalt_material())
    scene.world = _sky_world(sun_elevation_deg, sun_azimuth_deg)
    for o in scene.objects:  # the captured light would double the sun
        if o.type == "LIGHT":
            o.hide_render = True
    sun_data = bpy.data.lights.new("permo_sun", type="SUN")
    sun_data.energy = 4.0
    sun_data.angle = math.radians(1.0)
    sun = bpy.data.objects.new("permo_sun", sun_data)
    scene.collection.objects.link(sun)
    # A sun light shines along its local -z: tilt it down from the zenith and turn it to the azimuth.
    sun.rotation_euler = (math.radians(90.0 - sun_elevation_deg), 0.0, math.radians(sun_azimuth_deg + 90.0))


# ------------------------------------------------------------------------------------------------
# Render
# ------------------------------------------------------------------------------------------------

def configure_render(scene, width: int, samples: int, engine: str) -> None:
    """Cycles on the CPU (works headless) or EEVEE; height follows the camera's film aspect."""
    scene.render.engine = "CYCLES" if engine == "cycles" else "BLENDER_EEVEE"
    if engine == "cycles":
        scene.cycles.device = "CPU"
        scene.cycles.samples = samples
        scene.cycles.use_denoising = False  # not every build has OIDN; few samples look grainy instead
    # The importers set the lens and sensor fit that reproduce the field of view; only the image
    # aspect is ours to set.
    height = round(width / float(scene.get("permo_aspect", 16 / 9)))
    scene.render.resolution_x, scene.render.resolution_y = int(width), max(1, height)
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "PNG"
    scene.render.film_transparent = False


def render_frame(scene, out_png: str | Path, frame: int) -> Path:
    scene.frame_set(int(frame))
    scene.render.filepath = str(Path(out_png).resolve())
    bpy.ops.render.render(write_still=True)
    return Path(out_png)


def render_animation(scene, out_dir: str | Path) -> Path:
    out = Path(out_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    scene.render.filepath = str(out) + "/frame_"
    bpy.ops.render.render(animation=True)
    return out


# ------------------------------------------------------------------------------------------------
# Inspection
# ------------------------------------------------------------------------------------------------

def dump_poses(scene, frames: list[int]) -> dict:
    """Object names and types, the camera's lens, the 4x4 world matrices (row-major) of every
    vehicle and of the camera at ``frames``, and whether each vehicle is shown there."""
    out = {"objects": sorted([o.name, o.type] for o in scene.objects),
           "frame_range": [scene.frame_start, scene.frame_end], "fps": scene.render.fps / scene.render.fps_base,
           "vehicles": {}}
    cam = scene.camera
    if cam is not None:
        out["camera"] = {"name": cam.name, "lens_mm": cam.data.lens, "sensor_fit": cam.data.sensor_fit,
                         "aspect": float(scene.get("permo_aspect", 0.0)), "sensor_width_mm": cam.data.sensor_width,
                         "sensor_height_mm": cam.data.sensor_height, "shift_x": cam.data.shift_x,
                         "shift_y": cam.data.shift_y, "matrix_world": {}}
    for f in frames:
        scene.frame_set(int(f))
        for o in vehicle_objects(scene):
            out["vehicles"].setdefault(o.name, {})[str(int(f))] = [list(map(float, r)) for r in o.matrix_world]
            shown = not o.hide_render and min(o.matrix_world.to_scale()) > 1e-6  # glTF hides by scale 0
            out.setdefault("visible", {}).setdefault(o.name, {})[str(int(f))] = bool(shown)
        if cam is not None:
            out["camera"]["matrix_world"][str(int(f))] = [list(map(float, r)) for r in cam.matrix_world]
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="blender_import", description=__doc__.split("\n\n")[0])
    p.add_argument("scene", help="scene file: .usd, .usda, .usdc, .glb")
    p.add_argument("--fps", type=float, help="frame rate (default: from the file where readable)")
    p.add_argument("--environment", action="store_true", help="new ground, sky and sun instead of the captured ground")
    p.add_argument("--render", metavar="PNG", help="render one frame to this PNG")
    p.add_argument("--render-animation", metavar="DIR", help="render every frame of the clip into DIR")
    p.add_argument("--frame", type=int, help="frame to render (default: the middle of the clip)")
    p.add_argument("--resolution", type=int, default=640, metavar="WIDTH", help="image width in pixels (default 640)")
    p.add_argument("--samples", type=int, default=16, help="Cycles samples per pixel (default 16)")
    p.add_argument("--engine", choices=("cycles", "eevee"), default="cycles",
                   help="cycles (CPU, works headless; default) or eevee (needs a GPU context)")
    p.add_argument("--dump-json", metavar="JSON", help="write objects and vehicle world matrices here")
    p.add_argument("--frames", type=int, nargs="*", default=[], help="frames for --dump-json")
    p.add_argument("--save-blend", metavar="FILE", help="save the resulting .blend")
    return p


def script_argv(argv: list[str]) -> list[str]:
    """Arguments for this script: after ``--`` under ``blender --python``, else all but argv[0]."""
    return argv[argv.index("--") + 1:] if "--" in argv else argv[1:]


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(script_argv(sys.argv) if argv is None else argv)
    scene = import_scene(args.scene, args.fps)
    if args.dump_json:  # what was imported, before any environment is added
        Path(args.dump_json).write_text(json.dumps(dump_poses(scene, args.frames), indent=1))
    if args.environment:
        add_environment(scene)
    if args.render or args.render_animation:
        configure_render(scene, args.resolution, args.samples, args.engine)
        if args.render:
            frame = args.frame if args.frame is not None else (scene.frame_start + scene.frame_end) // 2
            render_frame(scene, args.render, frame)
        if args.render_animation:
            render_animation(scene, args.render_animation)
    if args.save_blend:
        bpy.ops.wm.save_as_mainfile(filepath=str(Path(args.save_blend).resolve()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
