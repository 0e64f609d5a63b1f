"""Animated falls (issue #5): DIR/animation.glb and DIR/animation.usdc of a run in which frozen
water pushes render off a brick wall (paper Fig. 15): a channel per fallen piece at its fall
time, pieces at rest on the ground, USD time samples over the run's frame range."""

import json

import numpy as np
import pytest

from deepweather import run
from deepweather.scene import Scene

# The mechanics test `freezing_behind_plaster_pushes_it_off_and_bricks_stay` at h = 10 mm, with
# its water given as initial water contents: a water-filled gap behind 15 mm of render freezes
# and the render falls off in ~140 small pieces within the first steps.
SCENE = """
[patch]
size = [0.15, 0.15, 0.08]
h = 0.01
air_margin = 0.02

[[layers]]
material = "lime_plaster"
thickness = 0.015

[[layers]]
material = "masonry"
thickness = 0.065

[masonry]
brick_length = 0.07
brick_height = 0.05
brick_width = 0.065
joint = 0.01

[[inserts]]
kind = "cavity"
min = [0.03, 0.03, 0.015]
max = [0.12, 0.12, 0.02]

[[climate.phases]]
duration_h = 1000.0
rain_mm_h = 0.0
temperature_c = -5.0

[simulation]
dt = 60.0
steps = 60
snapshot_every = 20
animate_falls = true
rigid_bricks = true

[mechanics]
ice_lens_rate_per_h = 30.0

[falls]
ground_y_m = -0.3

[materials.space]
theta_i = 1.0

[materials.lime_plaster]
theta_i = 0.285

[materials.brick]
theta_i = 0.152

[materials.mortar]
theta_i = 0.2
"""


@pytest.fixture(scope="module")
def animated_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("anim") / "run"
    path = out.parent / "frost.toml"
    path.write_text(SCENE)
    scene = Scene.from_toml(path)
    summary = run.run(scene, out, progress=False, outputs=run.SnapshotOutputs(smooth=False, fields=False))
    return out, summary


def test_pieces_fall_and_the_run_records_their_times(animated_run):
    out, summary = animated_run
    s = json.loads((out / "summary.json").read_text())
    assert s["fallen_pieces"], "render fell"
    assert s["animation"]["files"][0] == "animation.glb"
    a = s["animation"]
    assert len(a["pieces"]) == len(s["fallen_pieces"])
    for p, f in zip(a["pieces"], s["fallen_pieces"]):
        assert p["piece"] == f["id"] and p["time_s"] == f["time_s"]
        # animation time = lead-in + (fall time / dt) × seconds per step
        assert p["animation_s"] == pytest.approx(a["lead_in_s"] + f["time_s"] / s["dt_s"] * a["seconds_per_step"])


def test_pieces_end_at_rest_on_the_ground(animated_run):
    out, summary = animated_run
    solid = [p for p in summary["animation"]["pieces"] if p["mass_kg"] > 0]
    assert len(solid) > 0.5 * len(summary["animation"]["pieces"])
    for p in solid:
        # it lands (on the ground or on the pieces already there) and comes to rest
        assert p["landed_s"] is not None and p["rest_s"] is not None, p
        assert p["rest_s"] > p["landed_s"] > p["release_s"] >= p["animation_s"], p
        # its centre of mass rests on the ground (ground_y_m = -0.3), within a few pieces of it
        y = p["rest_position_m"][1]
        assert -0.3 < y < -0.3 + 0.1, p


def test_gltf_has_a_channel_per_fallen_piece_at_its_fall_time(animated_run):
    pygltflib = pytest.importorskip("pygltflib")
    out, summary = animated_run
    g = pygltflib.GLTF2().load(str(out / "animation.glb"))
    blob = g.binary_blob()
    names = {n.name: i for i, n in enumerate(g.nodes)}
    anim = g.animations[0]

    def times(sampler):
        acc = g.accessors[sampler.input]
        view = g.bufferViews[acc.bufferView]
        return np.frombuffer(blob, np.float32, acc.count, view.byteOffset + (acc.byteOffset or 0))

    by_node = {}
    for ch in anim.channels:
        by_node.setdefault(ch.target.node, {})[ch.target.path] = anim.samplers[ch.sampler]
    pieces = [p for p in summary["animation"]["pieces"] if p["mass_kg"] > 0]  # cavity air has no node
    for p in pieces:
        node = names[f"piece_{p['piece']:04d}"]
        chans = by_node[node]
        assert {"translation", "rotation", "scale"} <= set(chans)
        t = times(chans["translation"])
        assert t[0] == pytest.approx(p["animation_s"], abs=1e-5)
        assert t[-1] == pytest.approx(p["rest_s"], abs=1e-4)
        assert np.all(np.diff(t) > 0)
        assert g.accessors[chans["translation"].input].min[0] == pytest.approx(p["animation_s"], abs=1e-5)
    walls = [n for n in g.nodes if n.name and n.name.startswith("wall_")]
    assert len(walls) == len(summary["animation"]["snapshot_steps"]) == 4
    for n in walls:
        assert by_node[names[n.name]]["scale"].interpolation == "STEP"


def test_usd_has_time_samples_over_the_frame_range(animated_run):
    pxr = pytest.importorskip("pxr")
    from pxr import Usd, UsdGeom

    out, summary = animated_run
    stage = Usd.Stage.Open(str(out / "animation.usdc"))
    fps = stage.GetTimeCodesPerSecond()
    a = summary["animation"]
    last = a["lead_in_s"] + a["snapshot_steps"][-1] * a["seconds_per_step"]
    assert stage.GetStartTimeCode() == 0
    assert stage.GetEndTimeCode() >= last * fps - 1e-6
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    for p in [p for p in a["pieces"] if p["mass_kg"] > 0]:
        prim = stage.GetPrimAtPath(f"/deepweather/pieces/piece_{p['piece']:04d}")
        op = UsdGeom.Xformable(prim).GetOrderedXformOps()[0]
        samples = op.GetTimeSamples()
        assert len(samples) >= 3
        assert samples[0] == pytest.approx(p["animation_s"] * fps, abs=1e-3)
        assert samples[-1] <= stage.GetEndTimeCode() + 1e-6
    frames = stage.GetPrimAtPath("/deepweather/wall").GetChildren()
    assert len(frames) == 4
    for f in frames:
        assert UsdGeom.Imageable(f).GetVisibilityAttr().GetTimeSamples()
    del pxr


def test_blender_imports_the_gltf_with_a_working_timeline(animated_run):
    bpy = pytest.importorskip("bpy")
    out, summary = animated_run
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_scene.gltf(filepath=str(out / "animation.glb"))
    pieces = [o for o in bpy.data.objects if o.name.startswith("piece_")]
    assert len(pieces) == len([p for p in summary["animation"]["pieces"] if p["mass_kg"] > 0])
    animated = [o for o in pieces if o.animation_data and o.animation_data.action]
    assert len(animated) == len(pieces)
    scene = bpy.context.scene
    assert scene.frame_end > scene.frame_start
