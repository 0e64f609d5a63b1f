"""The Blender add-on under real bpy: the extension zip is complete; registered, it weathers
the selected faces of a wall mesh on ``small-wall`` into a collection with a material per voxel
type and visibility keyed per snapshot, cuts the patch out, and the result renders."""

import subprocess
import sys
import zipfile

import numpy as np
import pytest

from deepweather.blender import build


def test_extension_zip_has_manifest_addon_and_wheel(tmp_path):
    z = build.build_extension(tmp_path)
    m = build.read_manifest(z)
    assert m["id"] == "deepweather" and m["type"] == "add-on"
    assert m["blender_version_min"] >= "4.2.0"
    assert m["platforms"] == ["linux-x64"]
    names = zipfile.ZipFile(z).namelist()
    assert "__init__.py" in names and "weather.py" in names
    for w in m["wheels"]:
        assert w.removeprefix("./") in names
    wheel = tmp_path / "w.whl"
    wheel.write_bytes(zipfile.ZipFile(z).read(m["wheels"][0].removeprefix("./")))
    inner = zipfile.ZipFile(wheel).namelist()
    assert any(n.startswith("deepweather/_core") for n in inner)
    assert "deepweather/blender/addon/weather.py" in inner
    assert any(n.endswith(".dist-info/RECORD") for n in inner) and any(n.endswith(".dist-info/WHEEL") for n in inner)


def test_build_extension_command(tmp_path):
    r = subprocess.run([sys.executable, "-m", "deepweather", "blender", "build-extension", "-o", str(tmp_path)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert list(tmp_path.glob("deepweather-*.zip"))
    r = subprocess.run([sys.executable, "-m", "deepweather", "blender", "build-extension", "-o", str(tmp_path), "--wheel", "nope.whl"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1


@pytest.fixture(scope="module")
def bpy():
    bpy = pytest.importorskip("bpy", reason="bpy (deepweather[blender]) is not installed")
    from deepweather.blender import addon

    bpy.ops.wm.read_factory_settings(use_empty=True)
    addon.register()
    yield bpy
    addon.unregister()


def make_wall(bpy, size=1.0, cuts=25):
    """A 1 m × 1 m wall in the x–z plane facing −Y, a grid of (cuts × cuts) faces."""
    import bmesh

    me = bpy.data.meshes.new("wall")
    bm = bmesh.new()
    bmesh.ops.create_grid(bm, x_segments=cuts, y_segments=cuts, size=size / 2)
    bmesh.ops.rotate(bm, verts=bm.verts, cent=(0, 0, 0), matrix=__import__("mathutils").Matrix.Rotation(np.pi / 2, 3, "X"))
    bm.to_mesh(me)
    obj = bpy.data.objects.new("Wall", me)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    obj.select_set(True)
    return obj


def test_weather_selected_area(bpy, tmp_path):
    from mathutils import Vector

    from deepweather.blender.addon import weather

    wall = make_wall(bpy)
    n_faces = len(wall.data.polygons)
    # Select a 0.16 m × 0.16 m block of faces (4 × 4 of 0.04 m) near the middle.
    chosen = [p.index for p in wall.data.polygons if -0.08 < p.center.x < 0.08 and -0.1 < p.center.z < 0.06]
    assert len(chosen) == 16
    for p in wall.data.polygons:
        p.select = p.index in chosen
    sel = np.array([wall.data.vertices[v].co[:] for v in {v for p in wall.data.polygons if p.select for v in p.vertices}])
    frame = weather.selection_frame(wall)
    assert Vector(frame.normal).dot(Vector((0, -1, 0))) == pytest.approx(1.0, abs=1e-6) or Vector(frame.normal).dot(Vector((0, 1, 0))) == pytest.approx(1.0, abs=1e-6)
    assert frame.width == pytest.approx(0.16, abs=1e-6) and frame.height == pytest.approx(0.16, abs=1e-6)

    s = bpy.context.scene.deepweather
    s.preset, s.steps, s.snapshot_every, s.frames_per_snapshot = "small-wall", 10, 5, 4
    assert bpy.ops.deepweather.weather_selected() == {"FINISHED"}

    root = bpy.data.collections["Weathered Wall"]
    steps = sorted(c.name for c in root.children)
    assert steps == ["Weathered Wall step 000000", "Weathered Wall step 000005", "Weathered Wall step 000010"]
    objs = [o for c in root.children for o in c.objects]
    kinds = {o.data.materials[0].name for o in objs}
    assert {"dw_lime_plaster", "dw_brick", "dw_mortar", "dw_iron", "dw_concrete"} <= kinds
    # Visibility keyed per snapshot: at each snapshot's frames only its own objects render.
    for i, c in enumerate(sorted(root.children, key=lambda c: c.name)):
        bpy.context.scene.frame_set(1 + i * 4 + 1)
        for j, c2 in enumerate(sorted(root.children, key=lambda c: c.name)):
            for o in c2.objects:
                assert o.hide_render == (i != j), (i, j, o.name)
    assert bpy.context.scene.frame_end == 12
    # The patch sits on the selection, its exterior in the wall's plane, and replaces it.
    assert len(wall.data.polygons) == n_faces - 16
    patch = bpy.data.objects["Weathered Wall patch"]
    lo = np.min([[(o.matrix_world @ Vector(b))[k] for k in range(3)] for o in objs for b in o.bound_box], axis=0)
    hi = np.max([[(o.matrix_world @ Vector(b))[k] for k in range(3)] for o in objs for b in o.bound_box], axis=0)
    # Within a voxel or two (h = 5 mm; the smooth edges and the air margin aside).
    np.testing.assert_allclose([lo[0], lo[2]], [sel[:, 0].min(), sel[:, 2].min()], atol=0.011)
    np.testing.assert_allclose([hi[0], hi[2]], [sel[:, 0].max(), sel[:, 2].max()], atol=0.011)
    assert hi[1] > 0.05 and lo[1] > -0.03  # the patch lies behind the face (+Y, into the wall)
    assert patch is not None

    # Render the last snapshot with the wall, at low samples: not blank.
    from deepweather.render import bounds, place_camera_and_sun

    paint = bpy.data.materials.new("paint")
    paint.use_nodes = True
    paint.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = (0.05, 0.1, 0.4, 1.0)
    wall.data.materials.append(paint)
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = 4
    scene.render.resolution_x, scene.render.resolution_y = 96, 72
    scene.frame_set(scene.frame_end)
    lo, hi = bounds(objs)
    place_camera_and_sun(bpy, [a - 0.04 for a in lo], [b + 0.04 for b in hi], (96, 72))
    png = tmp_path / "addon.png"
    scene.render.filepath = str(png)
    bpy.ops.render.render(write_still=True)
    from PIL import Image

    img = np.asarray(Image.open(png).convert("RGB"), float) / 255
    assert img.std() > 0.03
    centre, corner = img[30:42, 42:54].mean((0, 1)), img[:6, :6].mean((0, 1))
    assert centre[0] > centre[2] - 0.02, "the middle shows the plaster patch"
    assert corner[2] > corner[0] + 0.02, "the corner shows the blue wall around it"


def test_runner_can_be_cancelled(bpy):
    from deepweather.blender.addon import weather
    from deepweather.scene import Scene

    r = weather.Runner(Scene.load("small-wall"), steps=100_000, snapshot_every=1000).start()
    import time

    deadline = time.time() + 30
    while r.progress == 0 and time.time() < deadline:
        time.sleep(0.02)
    r.cancel()
    r.join(30)
    assert r.done and r.cancelled and r.error is None
    assert r.progress < 1.0


def test_extension_installs_and_enables_in_blender(tmp_path):
    """Blender's own extension installer takes the zip: the bundled wheel lands in the
    extensions' site-packages and the add-on's operator and settings are registered."""
    pytest.importorskip("bpy", reason="bpy (deepweather[blender]) is not installed")
    z = build.build_extension(tmp_path / "dist")
    code = f"""
import bpy
r = bpy.ops.extensions.package_install_files(filepath={str(z)!r}, repo="user_default", enable_on_install=True)
assert r == {{"FINISHED"}}, r
assert "bl_ext.user_default.deepweather" in bpy.context.preferences.addons.keys()
assert hasattr(bpy.types.Scene, "deepweather")
assert bpy.ops.deepweather.weather_selected.idname() == "DEEPWEATHER_OT_weather_selected"
print("INSTALLED")
"""
    home = tmp_path / "home"
    home.mkdir()
    import os

    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                       env={**os.environ, "HOME": str(home), "XDG_CONFIG_HOME": str(home / ".config")})
    assert "INSTALLED" in r.stdout, r.stdout[-2000:] + r.stderr[-2000:]
    site = list(home.glob(".config/blender/*/extensions/.local/lib/python3.*/site-packages/deepweather"))
    assert site and list(site[0].glob("_core*")), "the bundled wheel was not installed"
