"""Per-cell fields of a snapshot for ParaView: ``DIR/fields/NNNNNN.vti`` (VTK XML ImageData,
written and read with the ``vtk`` package).

One cell of the image per lattice cell, patch axes (x across, y up, z into the wall; the air
margin in front of the exterior face is included, so the origin is at z = −margin·h), metres.
Cell arrays:

- ``material`` (int16): code into :data:`deepweather.MATERIALS`, −1 = empty or fallen; the
  names are in the field array ``material_names``;
- ``saturation`` (float32, 0–1);
- ``displacement`` (float32 × 3, m) from the home cell centre, and ``displacement_magnitude`` (m);
- ``damage`` (float32, 0–1): broken fraction of the springs the voxel had to the voxels homed
  in its 18 neighbouring cells (0 for empty cells).

Field data: ``step``, ``time_s``, ``h_m``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from deepweather.meshes import VoxelGrid, voxel_grid
from deepweather.simulation import MATERIALS

ARRAYS = ("material", "saturation", "displacement", "displacement_magnitude", "damage")


def field_arrays(sim, grid: VoxelGrid | None = None) -> tuple[VoxelGrid, dict[str, np.ndarray]]:
    """The cell arrays of :data:`ARRAYS` (indexed ``[ix, iy, kz]``) from ``grid``, the
    :func:`~deepweather.meshes.voxel_grid` of ``sim`` as it made it (made here if not given)."""
    grid = grid if grid is not None else voxel_grid(sim)
    if grid.damage is None or grid.displacement_magnitude is None:
        raise ValueError("fields need a grid with damage and displacement magnitude: make it with deepweather.meshes.voxel_grid(sim)")
    arrays = {
        "material": grid.material,
        "saturation": grid.saturation,
        "displacement": grid.displacement,
        "displacement_magnitude": grid.displacement_magnitude,
        "damage": grid.damage,
    }
    return grid, arrays


def write_vti(sim, path: str | Path, grid: VoxelGrid | None = None) -> Path:
    """Writes the fields of ``sim``'s current state (``grid``: its
    :func:`~deepweather.meshes.voxel_grid`, if already made) to ``path`` (VTK XML ImageData,
    zlib at level 1: on the standard wall 2.4× faster to write than VTK's default level 5,
    for a file 7 % larger)."""
    import vtk
    from vtk.util.numpy_support import numpy_to_vtk

    grid, arrays = field_arrays(sim, grid)
    nx, ny, nk = grid.material.shape
    img = vtk.vtkImageData()
    img.SetDimensions(nx + 1, ny + 1, nk + 1)  # points; the arrays live on the cells
    img.SetSpacing(grid.h, grid.h, grid.h)
    img.SetOrigin(0.0, 0.0, -grid.margin * grid.h)
    cd = img.GetCellData()
    for name, a in arrays.items():
        comps = a.shape[-1] if a.ndim == 4 else 1
        flat = np.ascontiguousarray(a.transpose(2, 1, 0, *range(3, a.ndim)).reshape(-1, comps) if comps > 1 else a.transpose(2, 1, 0).ravel())
        va = numpy_to_vtk(flat, deep=True)
        va.SetName(name)
        cd.AddArray(va)
    cd.SetActiveScalars("material")
    fd = img.GetFieldData()
    names = vtk.vtkStringArray()
    names.SetName("material_names")
    for m in MATERIALS:
        names.InsertNextValue(m)
    fd.AddArray(names)
    for name, value in (("step", sim.step_index), ("time_s", sim.time), ("h_m", grid.h)):
        v = vtk.vtkDoubleArray()
        v.SetName(name)
        v.InsertNextValue(float(value))
        fd.AddArray(v)
    w = vtk.vtkXMLImageDataWriter()
    path = Path(path)
    w.SetFileName(str(path))
    w.SetInputData(img)
    w.SetCompressorTypeToZLib()
    w.GetCompressor().SetCompressionLevel(1)
    w.SetDataModeToAppended()
    w.EncodeAppendedDataOff()
    if not w.Write():
        raise OSError(f"{path}: VTK could not write the file")
    return path


@dataclass
class Fields:
    """A snapshot's fields read back: arrays indexed ``[ix, iy, kz]``."""

    h: float
    origin: tuple[float, float, float]
    step: int
    time_s: float
    material_names: list[str]
    arrays: dict[str, np.ndarray]

    def axis(self, k: int) -> np.ndarray:
        """Cell-centre coordinates along axis ``k`` (0 x, 1 y, 2 z), m."""
        n = self.arrays["material"].shape[k]
        return self.origin[k] + (np.arange(n) + 0.5) * self.h


def read_vti(path: str | Path) -> Fields:
    """Reads a ``.vti`` written by :func:`write_vti`."""
    import vtk
    from vtk.util.numpy_support import vtk_to_numpy

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file")
    r = vtk.vtkXMLImageDataReader()
    r.SetFileName(str(path))
    r.Update()
    img = r.GetOutput()
    px, py, pz = img.GetDimensions()
    nx, ny, nk = px - 1, py - 1, pz - 1
    if nx <= 0 or ny <= 0 or nk <= 0:
        raise ValueError(f"{path}: not a deepweather fields file (no cells)")
    cd = img.GetCellData()
    arrays = {}
    for i in range(cd.GetNumberOfArrays()):
        a = cd.GetArray(i)
        v = vtk_to_numpy(a)
        if v.ndim == 2:
            v = v.reshape(nk, ny, nx, v.shape[1]).transpose(2, 1, 0, 3)
        else:
            v = v.reshape(nk, ny, nx).transpose(2, 1, 0)
        arrays[a.GetName()] = np.ascontiguousarray(v)
    fd = img.GetFieldData()
    names_arr = fd.GetAbstractArray("material_names")
    names = [names_arr.GetValue(i) for i in range(names_arr.GetNumberOfValues())] if names_arr else list(MATERIALS)

    def scalar(name, default=0.0):
        a = fd.GetArray(name)
        return a.GetValue(0) if a is not None else default

    return Fields(
        h=img.GetSpacing()[0],
        origin=tuple(img.GetOrigin()),
        step=int(scalar("step")),
        time_s=float(scalar("time_s")),
        material_names=names,
        arrays=arrays,
    )
