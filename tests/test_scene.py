"""Scenes: presets load, overrides apply, and every bad scene gives its exact one-line message."""

import subprocess
import sys
from pathlib import Path

import pytest

import deepweather as dw

GOOD = """
[patch]
size = [0.1, 0.1, 0.05]
h = 0.005
[[layers]]
material = "lime_plaster"
thickness = 0.02
[[layers]]
material = "brick"
thickness = 0.03
"""

# (what is wrong, TOML text, exact message after "FILE: ")
BAD = [
    ("unknown key", GOOD + "[simulation]\nstepz = 3\n",
     "simulation.stepz: unknown field `stepz`, expected one of `dt`, `steps`, `snapshot_every`, `seed`, `threads`, `transport`, `time_acceleration`, `rigid_bricks`, `animate_falls`, `checkpoint_every`"),
    ("wrong type", GOOD + '[simulation]\ndt = "fast"\n',
     'simulation.dt: invalid type: string "fast", expected f64'),
    ("nan", GOOD + "[simulation]\ndt = nan\n", "simulation.dt: NaN is not a finite number"),
    ("inf", GOOD.replace("h = 0.005", "h = inf"), "patch.h: inf is not a finite number"),
    ("negative size", GOOD.replace("size = [0.1, 0.1, 0.05]", "size = [-0.1, 0.1, 0.05]"),
     "patch.size[0]: -0.1 is out of range: allowed 0.001 to 100 (the patch width in m)"),
    ("unknown material", GOOD.replace('"brick"', '"unobtainium"'),
     "layers[1].material: unknown material `unobtainium`; known: lime_plaster, cement_plaster, brick, mortar, concrete, iron, lead, wood, rust, ice, space, fixed or `masonry`"),
    ("zero-thickness layer", GOOD.replace("thickness = 0.02", "thickness = 0.0"),
     "layers[0].thickness: 0 is out of range: allowed 1e-9 to 100 (m, more than 0)"),
    ("layers thicker than the wall", GOOD.replace("thickness = 0.03", "thickness = 0.08"),
     "layers: the layers add up to 0.1 m, thicker than the wall (patch.size[2] = 0.05 m)"),
    ("pipe outside the wall", GOOD + '[[inserts]]\nkind = "pipe"\nouter_diameter = 0.02\nwall_thickness = 0.004\nposition = [0.5, 0.02]\n',
     "inserts[0].position[0]: 0.5 is out of range: allowed 0.01 to 0.09 (m: the pipe must lie inside the patch)"),
    ("pipe of wood", GOOD + '[[inserts]]\nkind = "pipe"\nmaterial = "wood"\nouter_diameter = 0.02\nwall_thickness = 0.004\nposition = [0.05, 0.02]\n',
     "inserts[0].material: `wood`: a pipe is `iron` or `lead`"),
    ("unknown insert kind", GOOD + '[[inserts]]\nkind = "tunnel"\n',
     "inserts[0].kind: unknown variant `tunnel`, expected one of `pipe`, `rebar`, `cavity`"),
    ("syntax error", GOOD + "[simulation\n", "(toml): syntax error at line 11, column 12: invalid table header expected `.`, `]`"),
    ("no layers", "[patch]\nh = 0.005\nlayers = []\n",
     "patch.layers: unknown field `layers`, expected one of `size`, `h`, `air_margin`, `origin`, `normal`, `up`"),
    ("empty layers", "layers = []\n", "layers: at least one [[layers]] entry is required"),
    ("theta_i above theta_s", GOOD + "[materials.brick]\ntheta_i = 0.5\n",
     "materials.brick.theta_i: 0.5 is more than theta_s = 0.19; the initial water content cannot exceed capacity"),
    ("unknown material override", GOOD + "[materials.kryptonite]\ndensity_kg_m3 = 1.0\n",
     "materials.kryptonite: unknown material `kryptonite`; known: lime_plaster, cement_plaster, brick, mortar, concrete, iron, lead, wood, rust, ice, space, fixed"),
    ("rain away from wall", GOOD + "[[climate.phases]]\nrain_direction = [0.0, -1.0, -1.0]\n",
     "climate.phases[0].rain_direction: [0.0, -1.0, -1.0] must point into the wall (z component > 0) for rain to reach it"),
    ("up parallel to normal", GOOD.replace("h = 0.005", "h = 0.005\nup = [0.0, 0.0, 1.0]"),
     "patch.up: [0.0, 0.0, 1.0] must be perpendicular to patch.normal [0.0, 0.0, 1.0] (cosine 1.000)"),
    ("enormous lattice", GOOD.replace("size = [0.1, 0.1, 0.05]", "size = [100.0, 100.0, 1.0]"),
     "patch: 20000×20000×206 = 82400000000 lattice cells is more than the 4000000000 allowed; raise patch.h or shrink patch.size"),
    ("not utf-8", None, "(file): not UTF-8 text (invalid byte at offset 3)"),
    ("rigidity threshold below zero", GOOD + "[simulation]\nrigid_bricks = -1.0\n",
     "simulation.rigid_bricks: -1 is out of range: allowed 0 to 1e13 (true, false or the Young's modulus in Pa above which bricks are rigid)"),
    ("rigidity threshold of the wrong type", GOOD + '[simulation]\nrigid_bricks = "yes"\n',
     'simulation.rigid_bricks: invalid type: string "yes", expected a boolean or a Young\'s modulus threshold in Pa'),
    ("restitution above one", GOOD + "[falls]\nrestitution = 2.0\n",
     "falls.restitution: 2 is out of range: allowed 0 to 1 (0–1)"),
    ("unknown falls key", GOOD + "[falls]\nground = 0.0\n",
     "falls.ground: unknown field `ground`, expected one of `ground_y_m`, `friction`, `restitution`, `eject_speed_m_s`, `seconds_per_step`, `substep_s`, `settle_s`, `key_rate_hz`"),
]


@pytest.mark.parametrize("what,text,message", BAD, ids=[b[0] for b in BAD])
def test_bad_scene_gives_exact_message(tmp_path, what, text, message):
    path = tmp_path / "scene.toml"
    if text is None:
        path.write_bytes(b"a =\xff\xfe 1\n")
    else:
        path.write_text(text)
    with pytest.raises(dw.SceneError) as e:
        dw.Scene.from_toml(path)
    assert e.value.args[0] == f"{path}: {message}"


def test_good_scene_and_overrides(tmp_path):
    path = tmp_path / "scene.toml"
    path.write_text(GOOD)
    s = dw.Scene.from_toml(path, [("simulation.dt", "0.5"), ("layers.0.thickness", "0.01"), ("materials.brick.young_modulus_pa", "1.2e10")])
    assert s.dt == 0.5
    resolved = s.to_toml()
    assert "young_modulus_pa = 12000000000.0" in resolved
    # The resolved scene re-parses to the same scene.
    again = tmp_path / "again.toml"
    again.write_text(resolved)
    assert dw.Scene.from_toml(again).to_toml() == resolved


@pytest.mark.parametrize("value, written", [("true", "true"), ("false", "false"), ("5e9", "5000000000.0"), ("12000000000", "12000000000.0")])
def test_rigid_bricks_is_a_flag_or_a_threshold(value, written):
    """`rigid_bricks` keeps accepting true/false and takes a Young's modulus threshold (Pa); the
    resolved scene writes it back as given."""
    scene = dw.Scene.from_preset("small-wall", [("simulation.rigid_bricks", value)])
    assert f"rigid_bricks = {written}" in scene.to_toml()


def test_override_errors_name_the_flag():
    with pytest.raises(dw.SceneError) as e:
        dw.presets.load("small-wall", [("simulation.dt", "-1")])
    assert e.value.args[0] == "small-wall (preset): simulation.dt: -1 is out of range: allowed 1e-6 to 86400 (s)"
    with pytest.raises(dw.SceneError) as e:
        dw.presets.load("small-wall", [("layers.9.thickness", "0.1")])
    assert "index 9 is past the end of `layers` (3 entries)" in e.value.args[0]


def test_every_preset_loads_and_lists():
    names = dw.presets.names()
    assert names == ["standard-wall", "rust-pipe", "plaster-on-brick", "ice-wall", "small-wall", "large-wall"]
    for name in names:
        assert dw.presets.load(name).description


def test_cli_bad_scene_exits_2_with_one_line(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(GOOD + "[simulation]\ndt = nan\n")
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "deepweather", "run", str(path), "--out", str(out)], capture_output=True, text=True)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0] == f"error: {path}: simulation.dt: NaN is not a finite number"
    assert "Traceback" not in r.stderr
    assert not out.exists(), "no partial output folder"


def test_cli_unknown_preset_and_bad_set(tmp_path):
    r = subprocess.run([sys.executable, "-m", "deepweather", "info", "no-such-wall"], capture_output=True, text=True)
    assert r.returncode == 2
    assert r.stderr.strip().startswith("error: no-such-wall: no such scene file or preset")
    r = subprocess.run([sys.executable, "-m", "deepweather", "info", "small-wall", "--set", "simulation.dt"], capture_output=True, text=True)
    assert r.returncode == 2
    assert r.stderr.strip() == "error: --set simulation.dt: expected KEY=VALUE, e.g. simulation.dt=0.5"
