"""Fields for ParaView: ``fields/NNNNNN.vti`` is VTK XML ImageData that VTK reads back, one
cell per lattice cell, with the state of the voxel homed there."""

from types import SimpleNamespace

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


def test_damage_is_the_broken_fraction_of_possible_springs():
    """Two voxels side by side along x share one spring (bit 0 of the first, bit 1 of the
    second); with it broken in both masks each has lost 1 of its 1 possible springs, and a
    third voxel further away with no neighbours has damage 0."""
    offsets = _core.neighbour_offsets()
    assert offsets[0] == [1, 0, 0] and offsets[1] == [-1, 0, 0]
    fake = SimpleNamespace(
        cells=np.array([[1, 1, 1], [2, 1, 1], [5, 5, 5]], np.uint32),
        fallen=np.zeros(3, bool),
        spring_masks=np.array([0, 0, 0], np.uint32),
    )
    grid = meshes.VoxelGrid(0.01, 0, np.full((8, 8, 8), -1, np.int16), np.zeros((8, 8, 8, 3), np.float32), np.zeros((8, 8, 8), np.float32))
    d = fields.damage(fake, grid)
    assert d[1, 1, 1] == 1.0 and d[2, 1, 1] == 1.0 and d[5, 5, 5] == 0.0
    fake.spring_masks = np.array([1 << 0, 1 << 1, 0], np.uint32)
    d = fields.damage(fake, grid)
    assert d.max() == 0.0


def test_run_writes_a_vti_per_snapshot(outputs_run):
    names = sorted(p.name for p in (outputs_run / "fields").glob("*.vti"))
    assert names == ["000000.vti", "000010.vti", "000020.vti"]
    f = fields.read_vti(outputs_run / "fields" / "000020.vti")
    assert f.step == 20
