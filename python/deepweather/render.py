"""Renders of a run folder with Blender Cycles through ``bpy`` (the ``render`` command; the
optional extra ``deepweather[blender]``).

Each snapshot's mesh (the smoothed ``NNNNNN.smooth.glb`` if the run wrote it, else the voxel
``NNNNNN.glb``) is imported into an empty scene, each material gets a Principled BSDF for its
voxel type, a camera faces the exterior of the wall from slightly above and to the side, and a
low sun grazes the face so that relief casts shadows. ``contact_sheet`` puts renders side by
side with their times, like paper Fig. 2.

Blender's axes: glTF Y-up becomes Z-up, so the wall's exterior faces −Y with x across and z up.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

INSTALL_HINT = "rendering needs Blender's bpy module: pip install 'deepweather[blender]' (bpy 4.5 LTS, Python 3.11)"

# Principled BSDF settings per voxel type beyond base colour, metalness and roughness.
EXTRA_LOOK = {
    "ice": {"Transmission Weight": 0.85, "IOR": 1.31, "Roughness": 0.08},
    "iron": {"Roughness": 0.4},
    "rust": {"Roughness": 0.95},
}


def have_bpy() -> bool:
    try:
        import bpy  # noqa: F401
    except ImportError:
        return False
    return True


def frame_meshes(run_dir: Path, prefer_smooth: bool = True) -> list[Path]:
    """The snapshot meshes of a run folder in step order (smooth ones where present)."""
    frames = sorted(p for p in (run_dir / "frames").glob("[0-9]*.glb") if re.fullmatch(r"\d+\.glb", p.name))
    if not frames:
        raise FileNotFoundError(f"{run_dir}: no frames/NNNNNN.glb (not a run folder?)")
    if prefer_smooth:
        frames = [p.with_suffix(".smooth.glb") if p.with_suffix(".smooth.glb").exists() else p for p in frames]
    return frames


def step_of(path: Path) -> int:
    return int(path.name.split(".")[0])


def select(frames: list[Path], frame: str) -> list[Path]:
    if frame == "all":
        return frames
    if frame == "last":
        return frames[-1:]
    try:
        n = int(frame)
    except ValueError:
        raise ValueError(f"--frame {frame}: expected a step number, last or all") from None
    match = [f for f in frames if step_of(f) == n]
    if not match:
        raise ValueError(f"--frame {frame}: no snapshot at step {n}; snapshots: {', '.join(str(step_of(f)) for f in frames)}")
    return match


def _material(bpy, name: str, looks: dict):
    rgb, metal, rough = looks.get(name, ([0.7, 0.7, 0.7], 0.0, 0.8))
    mat = bpy.data.materials.new(f"dw_{name}")
    mat.use_nodes = True
    bsdf = mat.node_tree.nodes.get("Principled BSDF")
    bsdf.inputs["Base Color"].default_value = (*rgb, 1.0)
    bsdf.inputs["Metallic"].default_value = metal
    bsdf.inputs["Roughness"].default_value = rough
    for k, v in EXTRA_LOOK.get(name, {}).items():
        if k in bsdf.inputs:
            bsdf.inputs[k].default_value = v
    return mat


def setup_scene(bpy, samples: int, size: tuple[int, int]):
    """An empty scene set up for CPU Cycles."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = samples
    scene.cycles.use_adaptive_sampling = True
    scene.cycles.max_bounces = 6
    try:
        scene.cycles.use_denoising = True
        scene.cycles.denoiser = "OPENIMAGEDENOISE"
    except (AttributeError, TypeError):
        scene.cycles.use_denoising = False
    scene.render.resolution_x, scene.render.resolution_y = size
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "PNG"
    scene.render.film_transparent = False
    world = bpy.data.worlds.new("dw_world")
    world.use_nodes = True
    bg = world.node_tree.nodes.get("Background")
    bg.inputs["Color"].default_value = (0.55, 0.62, 0.72, 1.0)
    bg.inputs["Strength"].default_value = 0.35
    scene.world = world
    return scene


def import_glb(bpy, glb: Path, looks: dict, collection=None) -> list:
    """Imports ``glb``; gives each object the Principled material of its voxel type; returns
    the new mesh objects."""
    before = set(bpy.data.objects)
    with _quiet_stdout(fds=(1, 2)):  # the importer logs every node
        bpy.ops.import_scene.gltf(filepath=str(glb))
    objs = [o for o in bpy.data.objects if o not in before and o.type == "MESH"]
    mats = {}
    for o in objs:
        name = _voxel_type(o)
        if name not in mats:
            mats[name] = bpy.data.materials.get(f"dw_{name}") or _material(bpy, name, looks)
        o.data.materials.clear()
        o.data.materials.append(mats[name])
        if collection is not None:
            for c in list(o.users_collection):
                c.objects.unlink(o)
            collection.objects.link(o)
    return objs


def _voxel_type(obj) -> str:
    if obj.data.materials and obj.data.materials[0] is not None:
        return re.sub(r"\.\d+$", "", obj.data.materials[0].name).removeprefix("dw_")
    return re.sub(r"\.\d+$", "", obj.name)


def bounds(objs) -> tuple[list[float], list[float]]:
    from mathutils import Vector

    lo = [math.inf] * 3
    hi = [-math.inf] * 3
    for o in objs:
        for c in o.bound_box:
            w = o.matrix_world @ Vector(c)
            for k in range(3):
                lo[k] = min(lo[k], w[k])
                hi[k] = max(hi[k], w[k])
    return lo, hi


def place_camera_and_sun(bpy, lo, hi, size, yaw_deg=24.0, pitch_deg=14.0, sun_elevation_deg=22.0, sun_azimuth_deg=-40.0):
    """A perspective camera facing the wall's exterior (−Y) from ``yaw``/``pitch`` off the
    normal, framing the bounds; a sun ``sun_elevation`` above the wall plane, from the side."""
    from mathutils import Vector

    scene = bpy.context.scene
    centre = Vector([(a + b) / 2 for a, b in zip(lo, hi)])
    extent = max(hi[0] - lo[0], hi[2] - lo[2], 1e-3)
    cam_data = bpy.data.cameras.new("dw_camera")
    cam_data.lens = 50.0
    cam_data.sensor_fit = "AUTO"
    cam = bpy.data.objects.new("dw_camera", cam_data)
    scene.collection.objects.link(cam)
    yaw, pitch = math.radians(yaw_deg), math.radians(pitch_deg)
    d = Vector((math.sin(yaw) * math.cos(pitch), -math.cos(yaw) * math.cos(pitch), math.sin(pitch)))
    fov = 2 * math.atan(cam_data.sensor_width / (2 * cam_data.lens))
    aspect = size[0] / size[1]
    fit = extent / (2 * math.tan(fov / 2)) * (1.0 if aspect >= 1 else 1.0 / aspect)
    cam.location = centre + d * (fit * 1.35 + (hi[1] - lo[1]))
    cam.rotation_euler = (-d).to_track_quat("-Z", "Y").to_euler()
    scene.camera = cam
    cam_data.clip_end = 100.0
    sun_data = bpy.data.lights.new("dw_sun", type="SUN")
    sun_data.energy = 5.0
    sun_data.angle = math.radians(1.0)
    sun = bpy.data.objects.new("dw_sun", sun_data)
    scene.collection.objects.link(sun)
    # Towards the sun: mostly along the wall face (grazing, ``sun_elevation`` off the face),
    # from above and to the left (``sun_azimuth`` from the vertical, in the face's plane).
    g, a = math.radians(sun_elevation_deg), math.radians(sun_azimuth_deg)
    along = Vector((math.sin(a), 0.0, math.cos(a)))
    to_sun = (along * math.cos(g) + Vector((0.0, -1.0, 0.0)) * math.sin(g)).normalized()
    sun.rotation_euler = (-to_sun).to_track_quat("-Z", "Y").to_euler()
    return cam, sun


def render_frame(glb: Path, png: Path, samples: int = 32, size=(960, 720), hide=()) -> Path:
    """Renders one snapshot mesh to ``png`` with Cycles on the CPU, leaving out the voxel
    types in ``hide`` (a cutaway: right for smoothed meshes, closed per material; a voxel
    GLB has no faces between two materials, so it would show holes)."""
    import bpy

    from deepweather import _core

    looks = {name: (rgb, metal, rough) for name, rgb, metal, rough in _core.material_looks()}
    setup_scene(bpy, samples, size)
    objs = import_glb(bpy, glb, looks)
    fallen = glb.parent / f"{step_of(glb):06d}.fallen.glb"
    if fallen.exists():  # the fallen pieces where they lie
        objs += import_glb(bpy, fallen, looks)
    for o in [o for o in objs if _voxel_type(o) in set(hide)]:
        bpy.data.objects.remove(o)
        objs.remove(o)
    if not objs:
        raise ValueError(f"{glb}: no meshes to render")
    for o in objs:
        if o.data.polygons:
            for p in o.data.polygons:
                p.use_smooth = glb.name.endswith(".smooth.glb")
    lo, hi = bounds(objs)
    place_camera_and_sun(bpy, lo, hi, size)
    png = Path(png).resolve()
    png.parent.mkdir(parents=True, exist_ok=True)
    bpy.context.scene.render.filepath = str(png)
    with _quiet_stdout():
        bpy.ops.render.render(write_still=True)
    return png


class _quiet_stdout:
    """Silences Blender's logs (written to the file descriptors, not sys.stdout); errors
    still arrive as exceptions from the operators."""

    def __init__(self, fds=(1,)):
        self.fds = fds

    def __enter__(self):
        import os
        import sys

        sys.stdout.flush()
        sys.stderr.flush()
        self._null = os.open(os.devnull, os.O_WRONLY)
        self._saved = [os.dup(fd) for fd in self.fds]
        for fd in self.fds:
            os.dup2(self._null, fd)
        return self

    def __exit__(self, *exc):
        import os
        import sys

        sys.stdout.flush()
        sys.stderr.flush()
        for fd, saved in zip(self.fds, self._saved):
            os.dup2(saved, fd)
            os.close(saved)
        os.close(self._null)
        return False


def contact_sheet(pngs: list[Path], labels: list[str], out: Path, columns: int | None = None) -> Path:
    """Renders side by side (up to ``columns`` a row) with a label under each, like Fig. 2."""
    from PIL import Image, ImageDraw, ImageFont

    imgs = [Image.open(p).convert("RGB") for p in pngs]
    w, h = imgs[0].size
    columns = columns or min(len(imgs), 4)
    rows = (len(imgs) + columns - 1) // columns
    pad, label_h = 8, max(18, h // 12)
    sheet = Image.new("RGB", (columns * (w + pad) + pad, rows * (h + label_h + pad) + pad), (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    try:
        font = ImageFont.load_default(size=int(label_h * 0.7))
    except TypeError:
        font = ImageFont.load_default()
    for i, (img, label) in enumerate(zip(imgs, labels)):
        r, c = divmod(i, columns)
        x, y = pad + c * (w + pad), pad + r * (h + label_h + pad)
        sheet.paste(img.resize((w, h)), (x, y))
        draw.text((x + 4, y + h + 2), label, fill=(20, 20, 20), font=font)
    out = Path(out)
    sheet.save(out)
    return out


def snapshot_times(run_dir: Path) -> dict[int, float]:
    """step → simulated time, s (from stats.csv)."""
    import csv

    times = {}
    with open(run_dir / "stats.csv", newline="") as f:
        for row in csv.DictReader(f):
            times[int(float(row["step"]))] = float(row["time_s"])
    return times


def render_run(run_dir: str | Path, frame: str = "last", samples: int = 32, size=(960, 720), sequence: bool = False,
               out: str | Path | None = None, voxels: bool = False, progress=None, hide=()) -> list[Path]:
    """Renders the chosen snapshots of a run folder into ``DIR/renders/NNNNNN.png`` (or
    ``out``); with ``sequence``, also ``sequence.png``, a contact sheet over time (all
    snapshots, or up to 6 evenly spaced ones when ``frame`` is ``last``)."""
    run_dir = Path(run_dir)
    frames = frame_meshes(run_dir, prefer_smooth=not voxels)
    chosen = select(frames, frame)
    if sequence and frame == "last":
        n = min(6, len(frames))
        chosen = [frames[round(i * (len(frames) - 1) / max(n - 1, 1))] for i in range(n)]
        chosen = list(dict.fromkeys(chosen))
    out = Path(out) if out else run_dir / "renders"
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for i, glb in enumerate(chosen):
        png = render_frame(glb, out / f"{step_of(glb):06d}.png", samples=samples, size=size, hide=hide)
        written.append(png)
        if progress:
            progress(i + 1, len(chosen))
    if sequence:
        times = snapshot_times(run_dir)
        from deepweather.plot import time_unit

        unit, per = time_unit(max(times.values(), default=0.0))
        labels = [f"step {step_of(g)}, t = {times.get(step_of(g), 0.0) / per:.3g} {unit}" for g in chosen]
        written.append(contact_sheet(written[: len(chosen)], labels, out / "sequence.png"))
    return written
