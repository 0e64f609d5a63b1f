"""`deepweather building`: a region of a building model becomes a patch on its wall.

Test models are made here by the project's own code (deepweather.testmodels). Runs are coarse
(h = 1 cm) and short: they pin geometry, not physics.
"""

import json
import subprocess
import sys
import tomllib

import numpy as np
import pytest
import trimesh

import deepweather as dw
from deepweather import building as bld
from deepweather.testmodels import HOUSE, IFC_LAYERS, IFC_PIPE, ifc_wall_ids, make_house, make_ifc_house, make_slab

H = 0.01  # voxel edge of every run here, m
FAST = ["--steps", "2", "--set", f"patch.h={H}", "--set", "simulation.snapshot_every=2", "-q"]


def building(*args, check=True):
    r = subprocess.run([sys.executable, "-m", "deepweather", "building", *map(str, args)], capture_output=True, text=True)
    if check and r.returncode != 0:
        raise AssertionError(f"exit {r.returncode}: {r.stderr}")
    return r


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    d = tmp_path_factory.mktemp("models")
    return {
        "glb": make_house(d / "house.glb"),
        "obj_cm": make_house(d / "house_cm.obj", unit="cm"),
        "ifc": make_ifc_house(d / "house.ifc"),
        "slab": make_slab(d / "slab.glb"),
    }


# The front wall's exterior is the plane z = 3 m; this region avoids the window and the downpipe.
REGION = ((0.5, 0.2, 2.9), (2.0, 0.9, 3.1))


@pytest.fixture(scope="module")
def glb_run(models, tmp_path_factory):
    out = tmp_path_factory.mktemp("glb") / "run"
    lo, hi = REGION
    r = building(models["glb"], "--out", out, "--region", f"{','.join(map(str, lo))}:{','.join(map(str, hi))}", *FAST[:-1])
    return out, r


def _report(out):
    return json.loads((out / "building.json").read_text())


def _parts(glb, prefix):
    scene = trimesh.load(glb, force="scene")
    meshes = []
    for node in scene.graph.nodes_geometry:
        if node.startswith(prefix):
            t, g = scene.graph[node]
            m = scene.geometry[g].copy()
            m.apply_transform(t)
            meshes.append(m)
    return trimesh.util.concatenate(meshes)


def test_patch_lies_on_the_selected_wall_region(glb_run):
    """The patch covers the region on the front wall's exterior face, as thick as the wall."""
    out, r = glb_run
    p = _report(out)["patch"]
    lo, hi = np.array(REGION[0]), np.array(REGION[1])
    np.testing.assert_allclose(p["normal"], [0, 0, 1], atol=1e-9)
    np.testing.assert_allclose(p["up"], [0, 1, 0], atol=1e-9)
    np.testing.assert_allclose(p["origin_m"], [lo[0], lo[1], 3.0], atol=H)
    np.testing.assert_allclose(p["size_m"], [hi[0] - lo[0], hi[1] - lo[1], HOUSE["wall_thickness"]], atol=H)
    assert p["elements"] == ["wall_front"] and p["faces_outside"]
    # The simulated voxels in the building GLB sit on the wall, within one voxel.
    patch = _parts(out / "building" / "000002.glb", "patch/")
    np.testing.assert_allclose(patch.bounds, [[lo[0], lo[1], 3.0 - HOUSE["wall_thickness"]], [hi[0], hi[1], 3.0]], atol=H)
    # The scene the run used carries the placement.
    scene = tomllib.loads((out / "scene.toml").read_text())
    np.testing.assert_allclose(scene["patch"]["origin"], p["origin_m"])
    assert set(scene["boundary"]["fixed"]) == {"left", "right", "bottom", "top"}  # joined to the wall all round
    assert "no layer information" in r.stderr  # the template's layers, and the run says so


def test_heating_pipe_in_the_wall_becomes_a_pipe_insert(glb_run):
    out, _ = glb_run
    scene = tomllib.loads((out / "scene.toml").read_text())
    (pipe,) = scene["inserts"]
    hp = HOUSE["heating_pipe"]
    assert pipe["kind"] == "pipe" and pipe["axis"] == "x"
    np.testing.assert_allclose(pipe["outer_diameter"], 2 * hp["radius"], atol=H / 2)
    np.testing.assert_allclose(pipe["position"], [hp["y"] - REGION[0][1], hp["depth"]], atol=H / 2)


def test_cut_out_and_patch_neither_overlap_nor_leave_a_gap(glb_run):
    """Rays onto the front wall: within a voxel inside the patch's edges they pass through the
    cut-out building and hit the voxels; within a voxel outside, they hit the building's wall."""
    out, _ = glb_run
    p = _report(out)["patch"]
    glb = out / "building" / "000002.glb"
    house, patch = _parts(glb, "building/"), _parts(glb, "patch/")
    (x0, y0, _), (w, hgt, t) = p["origin_m"], p["size_m"]
    inside, outside = [], []
    e = 0.4 * H  # off the voxel faces' diagonals, where a ray may slip between two triangles
    for f in np.linspace(0.1, 0.9, 9) + 0.013:
        inside += [(x0 + e, y0 + f * hgt), (x0 + w - e, y0 + f * hgt), (x0 + f * w, y0 + e), (x0 + f * w, y0 + hgt - e)]
        outside += [(x0 - e, y0 + f * hgt), (x0 + w + e, y0 + f * hgt), (x0 + f * w, y0 - e), (x0 + f * w, y0 + hgt + e)]

    def first_z(mesh, pts):
        o = np.array([[x, y, 3.5] for x, y in pts])
        loc, ray, _ = mesh.ray.intersects_location(o, np.tile([0, 0, -1.0], (len(o), 1)), multiple_hits=True)
        z = np.full(len(o), -np.inf)
        np.maximum.at(z, ray, loc[:, 2])
        return z

    wall_back = 3.0 - t
    assert np.all(first_z(house, inside) < wall_back - 1e-3), "the building still covers the patch"
    np.testing.assert_allclose(first_z(patch, inside), 3.0, atol=1e-4)
    np.testing.assert_allclose(first_z(house, outside), 3.0, atol=1e-4)
    # No building triangle lies inside the patch box.
    c = house.triangles_center
    local = np.stack([c[:, 0] - x0, c[:, 1] - y0, 3.0 - c[:, 2]], 1)
    strictly_in = np.all((local > 1e-4) & (local < np.array([w, hgt, t]) - 1e-4), axis=1)
    assert not strictly_in.any()


def test_ifc_layers_and_pipe_are_honoured(models, tmp_path):
    """The IfcMaterialLayerSet (exterior first, mm) becomes the layers; the IfcPipeSegment a pipe."""
    out = tmp_path / "ifc"
    wall = ifc_wall_ids(models["ifc"])["Front wall"]
    r = building(models["ifc"], "--out", out, "--ifc-wall", wall, "--region", "1000,-50,500:2000,50,1500", *FAST)
    scene = tomllib.loads((out / "scene.toml").read_text())
    assert [ly["material"] for ly in scene["layers"]] == ["cement_plaster", "masonry", "lime_plaster"]
    np.testing.assert_allclose([ly["thickness"] for ly in scene["layers"]], [mm / 1000 for _, mm in IFC_LAYERS], atol=1e-9)
    np.testing.assert_allclose(scene["patch"]["size"], [1.0, 1.0, 0.275], atol=H)
    np.testing.assert_allclose(scene["patch"]["normal"], [0, -1, 0], atol=1e-9)
    (pipe,) = scene["inserts"]
    np.testing.assert_allclose(pipe["outer_diameter"], 2 * IFC_PIPE["radius_mm"] / 1000, atol=1e-9)
    np.testing.assert_allclose(pipe["wall_thickness"], IFC_PIPE["wall_mm"] / 1000, atol=1e-9)
    np.testing.assert_allclose(pipe["position"], [IFC_PIPE["z"] - 0.5, IFC_PIPE["y"]], atol=H / 2)
    # The generated voxels: each layer's depth range matches its thickness within one voxel.
    sim = dw.Simulation(dw.Scene.from_toml(out / "scene.toml"))
    names = np.array(dw.MATERIALS)[sim.materials]
    kz = sim.cells[:, 2].astype(int) - sim.lattice_dims[3]  # lattice z counts the air margin in front
    bounds = np.cumsum([0] + [mm / 1000 for _, mm in IFC_LAYERS])
    for i, group in enumerate([{"cement_plaster"}, {"brick", "mortar"}, {"lime_plaster"}]):
        sel = np.isin(names, list(group))
        depth = kz[sel].min() * H, (kz[sel].max() + 1) * H
        np.testing.assert_allclose(depth, bounds[i:i + 2], atol=H)
    assert (names == "iron").any()
    assert "no layer information" not in r.stderr
    # The building GLB stays in the IFC's millimetres.
    house = _parts(out / "building" / "000002.glb", "building/")
    np.testing.assert_allclose(house.bounds, [[0, 0, 0], [4000, 3000, 2700]], atol=1.0)


def test_units_honoured(models, glb_run, tmp_path):
    """The same house in centimetres (OBJ, --units cm) gives the same patch in metres and a
    building GLB in centimetres."""
    out = tmp_path / "cm"
    lo, hi = (np.array(REGION) * 100).tolist()
    building(models["obj_cm"], "--out", out, "--units", "cm", "--region", f"{','.join(map(str, lo))}:{','.join(map(str, hi))}", *FAST)
    p_cm, p_m = _report(out)["patch"], _report(glb_run[0])["patch"]
    np.testing.assert_allclose(p_cm["origin_m"], p_m["origin_m"], atol=1e-6)
    np.testing.assert_allclose(p_cm["size_m"], p_m["size_m"], atol=1e-6)
    glb = out / "building" / "000002.glb"
    np.testing.assert_allclose(_parts(glb, "building/").bounds, [[-30, -20, -30], [430, 290, 330]], atol=0.01)
    np.testing.assert_allclose(_parts(glb, "patch/").bounds, [[50, 20, 270], [200, 90, 300]], atol=H * 100)


def test_face_point_and_size(models, tmp_path):
    out = tmp_path / "fp"
    building(models["glb"], "--out", out, "--face-point", "1.0,1.0,3.0", "--size", "0.6,0.4", *FAST)
    p = _report(out)["patch"]
    np.testing.assert_allclose(p["origin_m"], [0.7, 0.8, 3.0], atol=H)
    np.testing.assert_allclose(p["size_m"][:2], [0.6, 0.4], atol=H)


@pytest.mark.parametrize("model, args, message", [
    ("glb", ["--region", "10,10,10:11,11,11"], "touches no wall surface"),
    ("slab", ["--region", "0,-1,0:4,1,3"], "has no wall"),
    ("glb", ["--face-point", "1,1,9", "--size", "1,1"], "no wall surface within"),
    ("ifc", ["--ifc-wall", "nosuchid"], "no element with this GlobalId"),
])
def test_no_wall_is_a_one_line_error_and_no_output(models, tmp_path, model, args, message):
    out = tmp_path / "out"
    r = building(models[model], "--out", out, *args, *FAST[:-1], check=False)  # progress on: still one line
    assert r.returncode == 2, r.stderr
    assert message in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not out.exists()


def test_material_names_map_through_the_table():
    assert bld.map_material("Cement render") == "cement_plaster"
    assert bld.map_material("Gypsum plaster") == "lime_plaster"
    assert bld.map_material("Brick") == "masonry"
    assert bld.map_material("Reinforced concrete C30/37") == "concrete"
    assert bld.map_material("lime_plaster") == "lime_plaster"
    assert bld.map_material("Brick", {"brick": "brick"}) == "brick"
    assert bld.map_material("Unobtainium") is None


def test_wall_end_is_free_and_joints_are_fixed(models, tmp_path):
    """A patch at the front wall's left end: nothing beyond its left side (the house's corner),
    the wall continues right and above, the slab is below, the left wall is behind it."""
    out = tmp_path / "end"
    building(models["glb"], "--out", out, "--region", "0,1.0,2.9:0.2,1.6,3.1", *FAST)
    p = _report(out)["patch"]
    np.testing.assert_allclose(p["origin_m"][0], 0.0, atol=H)
    assert set(p["fixed"]) == {"right", "bottom", "top", "back"}


def test_ifc_layer_without_a_match_names_the_mapping_option(models, tmp_path):
    model = bld.load_model(models["ifc"])
    wall = ifc_wall_ids(models["ifc"])["Front wall"]
    patch = bld.find_wall(model, H, region=bld.parse_region("1000,-50,500:2000,50,1500"), ifc_wall=wall)
    patch.ifc_layers = [("Unobtainium", patch.ifc_layers[0][1]), *patch.ifc_layers[1:]]
    with pytest.raises(bld.BuildingError, match=r"IFC layer 0 `Unobtainium` matches no deepweather material; map it with --material"):
        bld.scene_for(patch, "plaster-on-brick")
    scene, _ = bld.scene_for(patch, "plaster-on-brick", material_map={"unobtainium": "concrete"})
    assert "concrete" in scene.to_toml()


def test_ifc_without_walls_is_a_one_line_error(tmp_path):
    """The IFC house with its walls removed: only the pipe is left."""
    import ifcopenshell
    from ifcopenshell.api import root

    f = ifcopenshell.open(str(make_ifc_house(tmp_path / "house.ifc")))
    for wall in f.by_type("IfcWall"):
        root.remove_product(f, product=wall)
    f.write(str(tmp_path / "empty.ifc"))
    r = building(tmp_path / "empty.ifc", "--out", tmp_path / "out", "--region", "0,0,0:1,1,1", *FAST, check=False)
    assert r.returncode == 2 and "no IfcWall" in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not (tmp_path / "out").exists()


def test_make_example_writes_the_models(tmp_path):
    r = building("--make-example", tmp_path / "house.ifc")
    assert (tmp_path / "house.ifc").exists() and "Front wall" in r.stdout
    building("--make-example", tmp_path / "house.obj", "--units", "mm")
    assert "o wall_front" in (tmp_path / "house.obj").read_text()


def test_ifc_constituent_set_gives_layers_by_fraction(tmp_path):
    """Without a layer set, an IfcMaterialConstituentSet's fractions share the wall thickness."""
    import ifcopenshell
    from ifcopenshell.api import material

    f = ifcopenshell.open(str(make_ifc_house(tmp_path / "house.ifc")))
    (wall,) = [w for w in f.by_type("IfcWall") if w.Name == "Front wall"]
    material.unassign_material(f, products=[wall])
    cs = material.add_material_set(f, name="Mix", set_type="IfcMaterialConstituentSet")
    for name, fraction in [("Lime plaster", 0.2), ("Concrete", 0.8)]:
        material.add_constituent(f, constituent_set=cs, material=material.add_material(f, name=name)).Fraction = fraction
    material.assign_material(f, products=[wall], type="IfcMaterialConstituentSet", material=cs)
    f.write(str(tmp_path / "mix.ifc"))
    patch = bld.find_wall(bld.load_model(tmp_path / "mix.ifc"), H, region=bld.parse_region("1000,-50,500:2000,50,1500"))
    scene, _ = bld.scene_for(patch, "plaster-on-brick")
    assert patch.layers == [("lime_plaster", pytest.approx(0.055)), ("concrete", pytest.approx(0.22))]
    assert "ConstituentSet" in patch.layer_source


def test_open_meshes_are_sliced_by_the_patch_box(models):
    """A wall that is not a closed solid (a face missing) cannot go through the boolean: its
    faces are sliced by the box's planes, leaving nothing inside the box."""
    model = bld.load_model(models["glb"])
    patch = bld.find_wall(model, H, region=bld.parse_region("0.5,0.2,2.9:2.0,0.9,3.1"))
    (front,) = [e for e in model.elements if e.name == "wall_front"]
    front.mesh = trimesh.Trimesh(front.mesh.vertices, front.mesh.faces[1:], process=False)
    assert not front.mesh.is_volume
    cut = bld.cut_building(model, patch)
    wall = cut.geometry["building/wall_front"]
    local = patch.to_local(wall.triangles_center)
    inside = np.all((local > 1e-6) & (local < np.array([patch.width, patch.height, patch.thickness]) - 1e-6), axis=1)
    assert not inside.any()
    assert wall.area > 0.9 * (front.mesh.area - 2 * patch.width * patch.height)
