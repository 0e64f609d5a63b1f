"""Smoothed meshes of a snapshot (paper Fig. 11): per material, marching cubes over the
voxels' occupancy, vertices moved by the voxels' displacement, then Taubin smoothing and an
optional quadric decimation. Written as ``DIR/frames/NNNNNN.smooth.glb``.

Axes as every deepweather file (``mesh.rs``): glTF Y-up, metres, exterior face at z = 0 facing
+Z (patch depth z maps to glTF −z). Each material's occupancy is padded by one empty cell
before marching cubes (the core's, ``marching_cubes.rs``, whose face rule makes neighbouring
cubes agree; or scikit-image's Lewiner variant), so every material's mesh is closed —
watertight — before decimation.

No physics here: occupancy and displacements come from the bindings as numpy arrays.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from deepweather import _core
from deepweather.simulation import MATERIALS

SKIPPED_MATERIALS = ("space",)
"""Materials that are not solid and get no mesh (cavities and pores)."""


@dataclass(frozen=True)
class MeshOptions:
    """How the smoothed mesh is made."""

    smooth_iterations: int = 10
    """Taubin smoothing iterations (0 = the raw marching-cubes surface)."""
    decimate: float | None = None
    """Fraction of faces to keep (0–1) by quadric decimation; ``None`` keeps all."""
    step: int = 1
    """Marching-cubes step in cells (2 = a coarser surface with ~¼ of the faces)."""
    engine: str = "core"
    """Marching cubes of the core (``_core.marching_cubes``: parallel, closed surfaces) or of
    ``"skimage"`` (Lewiner); a step above 1 always uses scikit-image."""

    def __post_init__(self):
        if self.smooth_iterations < 0:
            raise ValueError(f"smooth_iterations = {self.smooth_iterations}: must be ≥ 0")
        if self.decimate is not None and not 0.0 < self.decimate <= 1.0:
            raise ValueError(f"decimate = {self.decimate}: must be in (0, 1]")
        if self.step < 1:
            raise ValueError(f"step = {self.step}: must be ≥ 1")
        if self.engine not in ("core", "skimage"):
            raise ValueError(f"engine = {self.engine!r}: must be 'core' or 'skimage'")


@dataclass
class VoxelGrid:
    """The wall's voxels splatted onto the lattice: material code per cell (−1 = empty) and
    displacement from the home cell centre, m (patch axes), for the voxels still in the wall.
    Arrays are indexed ``[ix, iy, kz]``."""

    h: float
    margin: int
    material: np.ndarray  # (nx, ny, nk) int16
    displacement: np.ndarray  # (nx, ny, nk, 3) float32
    saturation: np.ndarray  # (nx, ny, nk) float32
    damage: np.ndarray | None = None
    """(nx, ny, nk) float32: broken fraction of each voxel's possible springs (``fields.py``);
    ``None`` where not worked out."""
    displacement_magnitude: np.ndarray | None = None
    """(nx, ny, nk) float32, m; ``None`` where not worked out."""

    def centre(self, index: np.ndarray) -> np.ndarray:
        """Patch coordinates (m) of (fractional) cell indices (…, 3) = (ix, iy, kz)."""
        c = (np.asarray(index, np.float64) + 0.5) * self.h
        c[..., 2] -= self.margin * self.h
        return c


def voxel_grid(sim) -> VoxelGrid:
    """Splats the voxels of ``sim`` that are still in the wall onto its lattice (the core's
    ``cell_fields``, in one parallel pass; damage and displacement magnitude included)."""
    _, _, _, margin = sim.lattice_dims
    # The core's arrays are in lattice order (x fastest): their transposes are [ix, iy, kz].
    f = {k: np.moveaxis(v, (0, 1, 2), (2, 1, 0)) for k, v in sim._core.cell_fields().items()}
    return VoxelGrid(sim.scene.h, margin, f["material"], f["displacement"], f["saturation"], f["damage"], f["displacement_magnitude"])


def fallen_grid(sim) -> VoxelGrid | None:
    """The fallen voxels splatted onto a lattice of spacing h by their current (moved)
    positions, so that fallen pieces can be meshed like the wall; ``None`` if none fell."""
    fallen = np.asarray(sim.fallen, bool)
    if not fallen.any():
        return None
    h = sim.scene.h
    margin = sim.lattice_dims[3]
    from deepweather.animation import animate_falls, posed_positions

    # With animated falls the pieces are where their fall has taken them (on the ground).
    pos = (posed_positions(sim) if animate_falls(sim.scene) else sim.positions.astype(np.float64))[fallen]
    idx = np.floor(pos / h).astype(np.int64)
    idx[:, 2] += margin
    lo = idx.min(0)
    idx -= lo
    shape = tuple(int(x) for x in idx.max(0) + 1)
    material = np.full(shape, -1, np.int16)
    material[idx[:, 0], idx[:, 1], idx[:, 2]] = sim.materials[fallen]
    grid = VoxelGrid(h, margin, material, np.zeros(shape + (3,), np.float32), np.zeros(shape, np.float32))
    # Cell centres of this grid are offset by lo from the lattice's: carry that as displacement.
    grid.displacement[:] = (lo * h).astype(np.float32)
    return grid


def _box(occ: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The cells ``lo`` (inclusive) to ``hi`` (exclusive) of the box around the true cells of
    ``occ``, grown by one cell where the array allows; ``None`` if there are none."""
    if not occ.any():
        return None
    ends = []
    for axis in range(3):
        hit = np.flatnonzero(occ.any(axis=tuple(a for a in range(3) if a != axis)))
        ends.append((hit[0], hit[-1]))
    lo = np.maximum(np.array([a for a, _ in ends]) - 1, 0)
    hi = np.array([b for _, b in ends]) + 2
    return lo, hi


def smooth_meshes(grid: VoxelGrid, options: MeshOptions = MeshOptions()) -> dict[str, "trimesh.Trimesh"]:  # noqa: F821
    """One smoothed surface per material present, glTF axes, m, as trimesh meshes (the
    surfaces of :func:`smooth_surfaces`)."""
    import trimesh

    return {name: trimesh.Trimesh(vertices=v, faces=f, process=False) for name, (v, f) in smooth_surfaces(grid, options).items()}


def smooth_surfaces(grid: VoxelGrid, options: MeshOptions = MeshOptions()) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """One smoothed surface per material present: vertices (N, 3) float64 in glTF axes, m, and
    faces (M, 3) uint32, wound outwards. The smoothing is the core's (``_core.taubin``:
    trimesh's ``filter_taubin`` bit for bit, in parallel and in a few bytes per face), so
    without decimation or scikit-image's engine no trimesh, scipy or scikit-image is needed."""
    meshes = {}
    for code, name in enumerate(MATERIALS):
        if name in SKIPPED_MATERIALS:
            continue
        occ = grid.material == code
        box = _box(occ)
        if box is None:
            continue
        lo, hi = box
        sub = occ[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]]
        vol = np.pad(sub, 1).astype(np.float32)  # one empty cell all round: closed surfaces
        if min(vol.shape) < 2:
            continue
        core = options.engine == "core" and options.step == 1
        if core:
            verts, faces = _core.marching_cubes(np.ascontiguousarray(vol), 0.5)
            verts = verts.astype(np.float64)
        else:
            from skimage import measure

            verts, faces, _, _ = measure.marching_cubes(vol, level=0.5, step_size=options.step, allow_degenerate=False, method="lewiner")
            faces = faces.astype(np.uint32)
        if len(faces) == 0:
            continue
        # Vertex displacement: the mean displacement of the occupied cells around each
        # vertex (trilinear, weighted by occupancy); on a binary grid at level ½ each vertex
        # sits midway between one occupied and one empty cell and gets that cell's value.
        if core:
            # The core's vertices lie exactly there (t = ½ on each edge): that cell's value
            # read directly, the bits the interpolation gives.
            below, above = np.floor(verts).astype(np.intp), np.ceil(verts).astype(np.intp)
            cell = np.where((vol[tuple(below.T)] > 0)[:, None], below, above) + lo - 1
            d = grid.displacement[tuple(cell.T)]
        else:
            from scipy import ndimage

            disp = np.pad(grid.displacement[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]], ((1, 1), (1, 1), (1, 1), (0, 0)))
            coords = verts.T
            w = ndimage.map_coordinates(vol, coords, order=1, mode="nearest")
            d = np.stack([ndimage.map_coordinates(disp[..., k] * vol, coords, order=1, mode="nearest") for k in range(3)], 1)
            d /= np.maximum(w, 1e-6)[:, None]
        p = grid.centre(verts + lo - 1) + d
        del verts, d
        p[:, 2] = -p[:, 2]  # patch → glTF axes
        if _core.signed_volume6(p, faces) < 0:
            faces = np.ascontiguousarray(faces[:, ::-1])  # the z flip mirrored it: faces pointed inwards
        if options.smooth_iterations:
            p = _core.taubin(p, faces, lamb=0.5, nu=0.53, iterations=options.smooth_iterations)
        if options.decimate is not None and options.decimate < 1.0:
            import trimesh

            mesh = decimate(trimesh.Trimesh(vertices=p, faces=faces, process=False), options.decimate)
            p, faces = np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.uint32)
        meshes[name] = (p, faces)
    return meshes


def decimate(mesh, keep: float):
    """``mesh`` with about ``keep`` of its faces (quadric decimation, fast-simplification)."""
    try:
        import fast_simplification  # noqa: F401
    except ImportError as e:
        raise ImportError("decimation needs fast-simplification: pip install 'deepweather[outputs]'") from e
    return mesh.simplify_quadric_decimation(percent=1.0 - keep)


def write_glb(meshes: dict, path: str | Path) -> Path:
    """Writes ``meshes`` (material name → Trimesh, or (vertices, faces) as
    :func:`smooth_surfaces` gives) as one GLB, one node and PBR material per material, with
    the colours of the voxel GLB (``_core.material_looks``) and area-weighted vertex normals,
    so that viewers shade the surface smooth (``_core.write_mesh_glb``)."""
    path = Path(path)
    parts = []
    for name, m in meshes.items():
        v, f = m if isinstance(m, tuple) else (m.vertices, m.faces)
        parts.append((name, np.ascontiguousarray(v, np.float64), np.ascontiguousarray(f, np.uint32)))
    _core.write_mesh_glb(path, parts)
    return path


def export_smooth_glb(sim, path: str | Path, options: MeshOptions = MeshOptions(), grid: VoxelGrid | None = None) -> Path:
    """The smoothed mesh of ``sim``'s current state (``grid``: its :func:`voxel_grid`, if
    already made) as a GLB file."""
    return write_glb(smooth_surfaces(grid if grid is not None else voxel_grid(sim), options), path)


def export_fallen_glb(sim, path: str | Path, options: MeshOptions = MeshOptions()) -> Path | None:
    """The smoothed mesh of the fallen voxels (where they lie now) as a GLB; ``None`` and no
    file if nothing has fallen."""
    grid = fallen_grid(sim)
    if grid is None:
        return None
    return write_glb(smooth_surfaces(grid, options), path)


def missing_dependencies() -> list[str]:
    """The packages of the ``outputs`` extra that smoothed meshes need and are missing (found
    without importing them: trimesh alone takes most of a second)."""
    import importlib.util

    pairs = (("trimesh", "trimesh"), ("skimage", "scikit-image"), ("scipy", "scipy"))
    return [pkg for mod, pkg in pairs if importlib.util.find_spec(mod) is None]
