"""Smoothed meshes (paper Fig. 11): closed per material, where the voxels are, moved by the
voxels' displacement, fewer faces when decimated."""

import numpy as np
import pytest
import trimesh

import deepweather as dw
from deepweather import meshes


@pytest.fixture(scope="module")
def sim():
    return dw.Simulation(dw.presets.load("small-wall"))


@pytest.fixture(scope="module")
def grid(sim):
    return meshes.voxel_grid(sim)


def test_every_solid_material_gets_a_watertight_mesh(sim, grid):
    ms = meshes.smooth_meshes(grid)
    solid = {m for m, n in sim.voxel_counts().items() if n and m != "space"}
    assert set(ms) == solid
    for name, m in ms.items():
        assert m.is_watertight, name
        assert m.is_winding_consistent, name
        assert m.volume > 0, f"{name}: faces point inwards"


def test_smooth_volume_matches_the_voxels(sim, grid):
    """Marching cubes at level ½ chamfers each convex edge and corner by half a cell, and
    Taubin smoothing nearly keeps volume: thick materials keep their voxel volume to within a
    few per cent (10 % bound); thin ones lose more, so only these are checked."""
    ms = meshes.smooth_meshes(grid)
    h3 = sim.scene.h ** 3
    for name in ("lime_plaster", "concrete", "brick"):
        voxels = sim.voxel_counts()[name] * h3
        np.testing.assert_allclose(ms[name].volume, voxels, rtol=0.10, err_msg=name)


def test_mesh_lies_where_the_voxels_are_in_gltf_axes(sim, grid):
    """Y-up, exterior at z = 0 facing +Z, the wall towards −z, like the voxel GLB."""
    ms = meshes.smooth_meshes(grid, meshes.MeshOptions(smooth_iterations=0))
    nx, ny, nz, _ = sim.lattice_dims
    h = sim.scene.h
    lo = np.min([m.bounds[0] for m in ms.values()], axis=0)
    hi = np.max([m.bounds[1] for m in ms.values()], axis=0)
    np.testing.assert_allclose(lo, [0, 0, -nz * h], atol=h)
    np.testing.assert_allclose(hi, [nx * h, ny * h, 0], atol=h)


def test_vertices_follow_the_voxel_displacement(sim):
    """A uniform displacement d of every voxel moves the whole surface by d (patch z → −z)."""
    g = meshes.voxel_grid(sim)
    d = np.array([0.003, -0.002, 0.004], np.float32)
    g.displacement[:] = d
    base = meshes.smooth_meshes(meshes.voxel_grid(sim), meshes.MeshOptions(smooth_iterations=0))
    moved = meshes.smooth_meshes(g, meshes.MeshOptions(smooth_iterations=0))
    for name in base:
        np.testing.assert_allclose(moved[name].vertices - base[name].vertices, np.broadcast_to([d[0], d[1], -d[2]], base[name].vertices.shape), atol=1e-6)


def test_smoothing_rounds_the_staircase_of_the_pipe(grid):
    """The voxelised iron pipe is a staircase whose marching-cubes facets meet at 45°; the
    true surface is a cylinder, so smoothing must bring most facet angles well below that."""
    raw = meshes.smooth_meshes(grid, meshes.MeshOptions(smooth_iterations=0))["iron"]
    smooth = meshes.smooth_meshes(grid, meshes.MeshOptions(smooth_iterations=10))["iron"]
    p90 = lambda m: np.percentile(m.face_adjacency_angles, 90)  # noqa: E731
    assert p90(raw) == pytest.approx(np.pi / 4, abs=0.01)
    assert p90(smooth) < 0.7 * p90(raw)


def test_core_smoothing_is_trimeshs_taubin_filter(grid):
    """The core's Taubin smoothing (parallel, a few bytes per face) is trimesh's
    ``filter_taubin`` with its umbrella Laplacian, bit for bit, on every material's mesh."""
    raw = meshes.smooth_meshes(grid, meshes.MeshOptions(smooth_iterations=0))
    ours = meshes.smooth_meshes(grid, meshes.MeshOptions(smooth_iterations=10))
    assert set(raw) == set(ours)
    for name, m in raw.items():
        ref = trimesh.smoothing.filter_taubin(m.copy(), lamb=0.5, nu=0.53, iterations=10)
        assert np.array_equal(ours[name].faces, m.faces), name
        moved = np.abs(ref.vertices - m.vertices).max()
        assert moved > 0.05 * grid.h, f"{name}: the reference did not smooth"
        assert np.array_equal(ours[name].vertices, ref.vertices), name


def test_smooth_glb_has_vertex_normals_pointing_out(grid, tmp_path):
    """The smoothed GLB carries unit vertex normals (glTF viewers draw a mesh without them
    faceted), each along the normals of the faces around it (which point out of the solid:
    ``test_every_solid_material_gets_a_watertight_mesh``)."""
    import pygltflib

    ms = meshes.smooth_meshes(grid)
    path = meshes.write_glb(ms, tmp_path / "s.glb")
    doc = pygltflib.GLTF2().load(str(path))
    assert all(m.primitives[0].attributes.NORMAL is not None for m in doc.meshes)
    scene = trimesh.load(path, force="scene", process=False)
    assert {g.visual.material.name for g in scene.geometry.values()} == set(ms)
    for g in scene.geometry.values():
        name = g.visual.material.name
        n = np.asarray(g.vertex_normals)
        np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1, atol=1e-5, err_msg=name)
        np.testing.assert_allclose(g.vertices, ms[name].vertices, atol=1e-6, err_msg=name)
        face_n = g.face_normals
        along = np.einsum("ij,ij->i", n[g.faces].mean(1), face_n)
        assert np.median(along) > 0.9, name


def test_decimation_keeps_about_the_asked_fraction(grid):
    full = meshes.smooth_meshes(grid)["lime_plaster"]
    half = meshes.smooth_meshes(grid, meshes.MeshOptions(decimate=0.5))["lime_plaster"]
    assert 0.35 * len(full.faces) < len(half.faces) < 0.65 * len(full.faces)


def test_options_are_validated():
    with pytest.raises(ValueError, match="decimate"):
        meshes.MeshOptions(decimate=1.5)
    with pytest.raises(ValueError, match="smooth_iterations"):
        meshes.MeshOptions(smooth_iterations=-1)


def test_run_writes_a_smooth_glb_per_snapshot(outputs_run):
    names = sorted(p.name for p in (outputs_run / "frames").glob("*.smooth.glb"))
    assert names == ["000000.smooth.glb", "000010.smooth.glb", "000020.smooth.glb"]
    scene = trimesh.load(outputs_run / "frames" / "000020.smooth.glb", force="scene")
    mats = {g.visual.material.name for g in scene.geometry.values()}
    assert {"lime_plaster", "brick", "mortar", "iron", "concrete"} <= mats
    for g in scene.geometry.values():
        assert g.is_watertight


def test_run_options_switch_smooth_meshes_off_and_on(tmp_path):
    import subprocess
    import sys

    out = tmp_path / "r"
    subprocess.run([sys.executable, "-m", "deepweather", "run", "small-wall", "--out", str(out), "--steps", "0", "-q",
                    "--no-fields", "--smooth-iterations", "3", "--decimate", "0.5"], check=True, capture_output=True)
    assert (out / "frames" / "000000.smooth.glb").exists()
    assert not (out / "fields").exists() or not any((out / "fields").iterdir())
    out2 = tmp_path / "r2"
    subprocess.run([sys.executable, "-m", "deepweather", "run", "small-wall", "--out", str(out2), "--steps", "0", "-q", "--no-smooth"],
                   check=True, capture_output=True)
    assert not (out2 / "frames" / "000000.smooth.glb").exists()
    assert (out2 / "fields" / "000000.vti").exists()


def test_fallen_voxels_are_meshed_where_they_lie(sim):
    """Fallen voxels leave the wall mesh and come back, moved, as the fallen-pieces mesh:
    a 3 × 3 × 3 block of brick voxels dropped by 0.1 m gives one closed mesh around it."""
    from types import SimpleNamespace

    h = sim.scene.h
    block = np.array([[i, j, k] for i in range(3) for j in range(3) for k in range(3)], float)
    pos = (block + 0.5) * h + np.array([0.02, -0.1, 0.01])
    fake = SimpleNamespace(fallen=np.ones(27, bool), positions=pos.astype(np.float32), materials=np.full(27, dw.MATERIALS.index("brick"), np.uint8),
                           scene=sim.scene, lattice_dims=sim.lattice_dims)
    g = meshes.fallen_grid(fake)
    ms = meshes.smooth_meshes(g, meshes.MeshOptions(smooth_iterations=0))
    assert list(ms) == ["brick"] and ms["brick"].is_watertight
    lo, hi = ms["brick"].bounds
    # glTF axes: x, y as in the patch, z flipped; at level ½ the faces lie on the block's faces.
    np.testing.assert_allclose(lo, [0.02, -0.1, -(0.01 + 3 * h)], atol=1e-6)
    np.testing.assert_allclose(hi, [0.02 + 3 * h, -0.1 + 3 * h, -0.01], atol=1e-6)
    fake.fallen[:] = False
    assert meshes.fallen_grid(fake) is None
