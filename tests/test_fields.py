"""Fields for ParaView: ``fields/NNNNNN.vti`` is VTK XML ImageData that VTK reads back, one
cell per lattice cell, with the state of the voxel homed there."""

from pathlib import Path

import numpy as np
import pytest

vtk = pytest.importorskip("vtk")

import deepweather as dw  # noqa: E402
from deepweather import _core, fields, meshes  # noqa: E402


@pytest.fixture(scope="module")
def sim():
    return dw.Simulation(dw.presets.load("small-wall"))


def test_vti_reads_back_with_vtk(sim, tmp_path):
    path = fields.write_vti(sim, tmp_path / "f.vti")
    r = vtk.vtkXMLImageDataReader()
    r.SetFileName(str(path))
    r.Update()
    img = r.GetOutput()
    nx, ny, nz, margin = sim.lattice_dims
    assert img.GetNumberOfCells() == nx * ny * (nz + margin)
    np.testing.assert_allclose(img.GetSpacing(), [sim.scene.h] * 3)
    np.testing.assert_allclose(img.GetOrigin(), [0, 0, -margin * sim.scene.h], atol=1e-12)
    names = {img.GetCellData().GetArrayName(i) for i in range(img.GetCellData().GetNumberOfArrays())}
    assert names == set(fields.ARRAYS)
    assert img.GetCellData().GetArray("displacement").GetNumberOfComponents() == 3


def test_fields_hold_the_voxel_state(sim, tmp_path):
    f = fields.read_vti(fields.write_vti(sim, tmp_path / "f.vti"))
    mat = f.arrays["material"]
    counts = {m: int((mat == i).sum()) for i, m in enumerate(f.material_names)}
    assert {m: n for m, n in counts.items() if n} == {m: n for m, n in sim.voxel_counts().items() if n}
    # The voxel homed in each cell, and its values, at the right index.
    cells = sim.cells
    for v in (0, len(cells) // 2, len(cells) - 1):
        ix, iy, kz = cells[v]
        assert mat[ix, iy, kz] == sim.materials[v]
        assert f.arrays["saturation"][ix, iy, kz] == pytest.approx(float(sim.saturation[v]))
    # Cell centres: the exterior face is at z = 0, the air margin in front (z < 0) is empty.
    z = f.axis(2)
    assert (mat[:, :, z < 0] == -1).all()
    assert (mat[:, :, z > 0] >= 0).any()
    # At generation every voxel sits at its cell centre with all springs intact.
    np.testing.assert_allclose(f.arrays["displacement_magnitude"], 0.0, atol=1e-6)
    assert f.arrays["damage"].max() == 0.0
    assert f.step == 0 and f.h == pytest.approx(sim.scene.h)


def _recount(sim) -> dict[str, np.ndarray]:
    """The fields by numpy, voxel by voxel (``[ix, iy, kz]``): the core's ``cell_fields``
    must give these, bit for bit."""
    nx, ny, nz, margin = sim.lattice_dims
    shape = (nx, ny, nz + margin)
    h = sim.scene.h
    cells = sim.cells.astype(np.int64)
    keep = ~sim.fallen
    c = cells[keep]
    ix, iy, kz = c.T
    material = np.full(shape, -1, np.int16)
    material[ix, iy, kz] = sim.materials[keep]
    centre = (c + 0.5) * h
    centre[:, 2] -= margin * h
    displacement = np.zeros(shape + (3,), np.float32)
    displacement[ix, iy, kz] = sim.positions[keep] - centre.astype(np.float32)
    saturation = np.zeros(shape, np.float32)
    saturation[ix, iy, kz] = sim.saturation[keep]
    # Damage: of the 18 neighbour cells that are some voxel's home (fallen voxels included),
    # the share whose spring bit is cleared. A padded flat grid keeps every index in range.
    px, py, pz = shape[0] + 2, shape[1] + 2, shape[2] + 2
    flat = lambda q: (q[:, 0] + 1) * py * pz + (q[:, 1] + 1) * pz + (q[:, 2] + 1)  # noqa: E731
    homed = np.zeros(px * py * pz, bool)
    homed[flat(cells)] = True
    idx = flat(c)
    masks = sim.spring_masks[keep]
    possible = np.zeros(len(c), np.uint8)
    broken = np.zeros(len(c), np.uint8)
    for k, (dx, dy, dz) in enumerate(_core.neighbour_offsets()):
        has = homed[idx + (dx * py * pz + dy * pz + dz)]
        possible += has
        broken += has & ((masks >> np.uint32(k)) & 1 == 0)
    damage = np.zeros(shape, np.float32)
    damage[ix, iy, kz] = broken / np.maximum(possible, 1)
    magnitude = np.linalg.norm(displacement, axis=-1).astype(np.float32)
    return {"material": material, "displacement": displacement, "saturation": saturation, "damage": damage,
            "displacement_magnitude": magnitude}


def test_fields_are_a_recount_of_a_cracked_wall_with_fallen_pieces():
    """After a wet pipe has cracked its cover and pushed pieces off (tests/fall_scene.toml),
    every cell array is the numpy recount's: fallen voxels' cells empty, their homes still
    counted for their neighbours' damage."""
    sim = dw.Simulation(dw.Scene.from_toml(Path(__file__).parent / "fall_scene.toml"))
    sim.step(60)
    assert sim.fallen.any(), "the cover should have fallen"
    _, arrays = fields.field_arrays(sim)
    want = _recount(sim)
    assert set(arrays) == set(want) == set(fields.ARRAYS)
    for name, a in want.items():
        assert arrays[name].shape == a.shape and arrays[name].dtype == a.dtype, name
        np.testing.assert_array_equal(arrays[name], a, err_msg=name)
    damage = arrays["damage"]
    assert 0.0 < damage.max() <= 1.0 and (damage[arrays["material"] < 0] == 0).all()
    assert (arrays["material"][tuple(sim.cells[sim.fallen].T)] == -1).all()


def test_run_writes_a_vti_per_snapshot(outputs_run):
    names = sorted(p.name for p in (outputs_run / "fields").glob("*.vti"))
    assert names == ["000000.vti", "000010.vti", "000020.vti"]
    f = fields.read_vti(outputs_run / "fields" / "000020.vti")
    assert f.step == 20


def test_fields_refuse_a_grid_without_damage(sim):
    """A grid made otherwise than by ``voxel_grid`` (here without damage) is refused with a
    message that says how to make one, instead of writing a file with holes."""
    g = meshes.voxel_grid(sim)
    bare = meshes.VoxelGrid(g.h, g.margin, g.material, g.displacement, g.saturation)
    with pytest.raises(ValueError, match="voxel_grid"):
        fields.field_arrays(sim, bare)
