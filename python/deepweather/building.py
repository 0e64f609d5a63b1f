"""Weathering a region of a building model (paper §4.1 and Fig. 1): the ``building`` command.

The workflow, one function each:

1. :func:`load_model` — an OBJ/glTF/GLB mesh (trimesh) or an IFC file (ifcopenshell) as
   elements in building coordinates, metres internally, with the model's own length unit
   remembered for the output (``--units`` for OBJ and glTF, the project unit for IFC).
2. :func:`find_wall` — the wall surface in the selection (a box ``--region``, a point
   ``--face-point`` with ``--size``, or an IFC wall by ``GlobalId``): vertical faces grouped
   into planes by normal and offset, the plane on the outside of the building covering the most
   of the selection wins; the wall's thickness is measured by rays along the inward normal;
   IFC layer sets become ``[[layers]]``, IFC pipe segments (or mesh parts named ``pipe…``)
   crossing the patch become pipe inserts; the sides where the patch joins the rest of the
   building are the fixed boundary.
3. :func:`scene_for` — the template scene with ``patch.size/origin/normal/up``, ``layers``,
   ``inserts`` and ``boundary.fixed`` overridden (then the user's ``--set``).
4. ``run.run`` — the simulation (``DIR/frames``, ``stats.csv``, ``summary.json``).
5. :func:`write_building_glbs` — per snapshot ``DIR/building/NNNNNN.glb``: the building in its
   own coordinates and units with the patch box cut out, the voxel mesh of the snapshot
   transformed from patch-local glTF axes (x across, y up, exterior +Z, origin at the exterior
   bottom-left corner) into building coordinates in its place.

Patch frame: ``n`` the outward normal, ``u`` up (the model's up axis made ⟂ n), ``a = u × n``
across; a patch-local glTF point p lies at ``origin + p.x·a + p.y·u + p.z·n`` (metres).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import List, Optional

import numpy as np
import typer

from deepweather._core import DeepweatherError


class BuildingError(DeepweatherError):
    """A building model, selection or layer mapping that cannot be used (one line, exit 2)."""


#: Metres per model unit (``--units``).
UNIT_SCALE = {"m": 1.0, "cm": 0.01, "mm": 0.001, "ft": 0.3048, "in": 0.0254}

#: IFC material names → deepweather materials: ``--material NAME=OURS`` first, then the first
#: row with a keyword contained in the lower-cased name, then a deepweather material name as
#: itself. "Brick" means brickwork: bricks in mortar joints (``masonry``, laid as the template's
#: ``[masonry]`` says); ``--material Brick=brick`` gives solid brick. Documented in
#: docs/MODEL.md ("Building import").
MATERIAL_KEYWORDS: list[tuple[tuple[str, ...], str]] = [
    (("cement_plaster", "cement plaster", "cement render", "cement-lime", "sand-cement", "sand cement", "stucco", "render"), "cement_plaster"),
    (("lime plaster", "lime render", "plaster", "gypsum", "skim"), "lime_plaster"),
    (("mortar",), "mortar"),
    (("brick", "masonry", "clay block", "clinker"), "masonry"),
    (("concrete", "screed", "cmu"), "concrete"),
    (("steel", "iron"), "iron"),
    (("lead",), "lead"),
    (("wood", "timber", "oak", "pine", "plywood", "osb"), "wood"),
    (("air", "cavity", "gap", "void"), "space"),
]

#: Kinds of elements: walls may carry the patch, pipes become inserts, the rest is scenery.
_PIPE_CLASSES = ("IfcPipeSegment", "IfcFlowSegment")
_WALL_CLASSES = ("IfcWall", "IfcCurtainWall")
_VERTICAL_SIN = math.sin(math.radians(10.0))  # a wall face's normal is within 10° of horizontal


@dataclass
class Element:
    """One part of the model: its triangles in building coordinates (metres)."""

    name: str
    kind: str  # "wall", "pipe" or "other"
    mesh: object  # trimesh.Trimesh
    ifc_class: str | None = None
    global_id: str | None = None
    entity: object = None  # the ifcopenshell entity (IFC only)
    material: object = None  # the trimesh material (for the output GLB)


@dataclass
class Model:
    """A building model: elements in metres, and how to write it back in its own units."""

    path: Path
    elements: list[Element]
    unit: str  # the model's length unit (a UNIT_SCALE key, or the IFC unit's name)
    scale: float  # metres per model unit
    up: np.ndarray  # unit up vector, building coordinates
    format: str  # "gltf", "obj" or "ifc"
    notes: list[str] = field(default_factory=list)
    ifc: object = None

    def combined(self, kinds=None, elements=None):
        """(mesh, face → element index) of the chosen elements."""
        import trimesh

        idx = [i for i, e in enumerate(self.elements) if (kinds is None or e.kind in kinds) and (elements is None or i in elements)]
        meshes = [self.elements[i].mesh for i in idx]
        if not meshes:
            return None, np.zeros(0, int)
        owner = np.concatenate([np.full(len(m.faces), i) for i, m in zip(idx, meshes)])
        return trimesh.util.concatenate(meshes), owner


@dataclass
class WallPatch:
    """Where the patch sits on the building and what it is made of (metres)."""

    origin: np.ndarray  # exterior bottom-left corner
    normal: np.ndarray  # outward
    up: np.ndarray
    across: np.ndarray
    width: float
    height: float
    thickness: float
    h: float
    elements: list[str]
    exterior: bool
    coverage: float
    layers: list[tuple[str, float]] | None = None  # exterior first; None = the template's
    layer_source: str = "template"
    ifc_layers: list[tuple[str, float]] | None = None  # the IFC names and thicknesses (m)
    pipes: list[dict] = field(default_factory=list)
    fixed: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def matrix(self) -> np.ndarray:
        """4×4: patch-local glTF coordinates (m) → building coordinates (m)."""
        m = np.eye(4)
        m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = self.across, self.up, self.normal, self.origin
        return m

    def to_local(self, pts) -> np.ndarray:
        """Building points (m) → patch axes (x across, y up, z depth into the wall), m."""
        d = np.asarray(pts, float) - self.origin
        return np.stack([d @ self.across, d @ self.up, -(d @ self.normal)], axis=-1)

    def box_corners(self) -> np.ndarray:
        """The 8 corners of the patch box (the cut-out), building coordinates, m."""
        c = []
        for x in (0.0, self.width):
            for y in (0.0, self.height):
                for z in (0.0, -self.thickness):
                    c.append(self.origin + x * self.across + y * self.up + z * self.normal)
        return np.array(c)

    def summary(self) -> dict:
        return {
            "origin_m": self.origin.tolist(),
            "normal": self.normal.tolist(),
            "up": self.up.tolist(),
            "across": self.across.tolist(),
            "size_m": [self.width, self.height, self.thickness],
            "h_m": self.h,
            "elements": self.elements,
            "faces_outside": self.exterior,
            "coverage": self.coverage,
            "layers": self.layers,
            "layer_source": self.layer_source,
            "ifc_layers": self.ifc_layers,
            "pipes": self.pipes,
            "fixed": self.fixed,
            "notes": self.notes,
        }


# ------------------------------------------------------------------------------------ loading


def load_model(path: str | Path, units: str | None = None, up_axis: str | None = None) -> Model:
    """Loads OBJ/glTF/GLB (trimesh) or IFC (ifcopenshell). ``units``: the length unit of an
    OBJ or glTF file (default metres, glTF's own unit); an IFC file's unit is its project's.
    ``up_axis``: ``x``, ``y`` or ``z`` (default: ``y`` for meshes, ``z`` for IFC)."""
    path = Path(path)
    if not path.exists():
        raise BuildingError(f"{path}: no such file")
    if units is not None and units not in UNIT_SCALE:
        raise BuildingError(f"--units {units}: expected one of {', '.join(UNIT_SCALE)}")
    suffix = path.suffix.lower()
    if suffix == ".ifc":
        model = _load_ifc(path, units)
    elif suffix in {".obj", ".glb", ".gltf"}:
        model = _load_mesh(path, units)
    else:
        raise BuildingError(f"{path}: unsupported model format `{path.suffix}` (use .obj, .glb, .gltf or .ifc)")
    if up_axis is not None:
        if up_axis not in ("x", "y", "z"):
            raise BuildingError(f"--up-axis {up_axis}: expected x, y or z")
        model.up = np.eye(3)["xyz".index(up_axis)]
    if not model.elements:
        raise BuildingError(f"{path}: the model has no geometry")
    return model


def _element_kind(name: str) -> str:
    n = name.lower()
    if "pipe" in n:
        return "pipe"
    if any(k in n for k in ("window", "glass", "door", "roof", "slab", "floor", "ground", "stair")):
        return "other"
    return "wall"


def _load_mesh(path: Path, units: str | None) -> Model:
    import trimesh

    unit = units or "m"
    scale = UNIT_SCALE[unit]
    try:
        if path.suffix.lower() == ".obj":
            scene = trimesh.load(path, force="scene", split_objects=True, split_groups=True, group_material=False, process=False)
        else:
            scene = trimesh.load(path, force="scene")
    except Exception as e:  # noqa: BLE001 — trimesh raises many kinds
        raise BuildingError(f"{path}: cannot read the model: {e}") from None
    elements = []
    for node in scene.graph.nodes_geometry:
        transform, geom_name = scene.graph[node]
        geom = scene.geometry[geom_name]
        if not isinstance(geom, trimesh.Trimesh) or len(geom.faces) == 0:
            continue
        m = geom.copy()
        m.apply_transform(transform)
        m.apply_scale(scale)
        name = str(node)
        elements.append(Element(name=name, kind=_element_kind(name), mesh=m, material=getattr(geom.visual, "material", None)))
    fmt = "obj" if path.suffix.lower() == ".obj" else "gltf"
    note = f"units: {unit} ({'--units' if units else 'OBJ assumed metres' if fmt == 'obj' else 'glTF metres'})"
    return Model(path=path, elements=elements, unit=unit, scale=scale, up=np.array([0.0, 1.0, 0.0]), format=fmt, notes=[note])


def _load_ifc(path: Path, units: str | None) -> Model:
    import ifcopenshell
    import ifcopenshell.geom
    import ifcopenshell.util.unit
    import trimesh

    try:
        f = ifcopenshell.open(str(path))
    except Exception as e:  # noqa: BLE001
        raise BuildingError(f"{path}: cannot read the IFC file: {e}") from None
    scale = float(ifcopenshell.util.unit.calculate_unit_scale(f))
    unit = next((k for k, v in UNIT_SCALE.items() if abs(v - scale) < 1e-12), f"{scale:g} m")
    if units is not None and abs(UNIT_SCALE[units] - scale) > 1e-12:
        raise BuildingError(f"--units {units}: {path} says its length unit is {unit}; leave --units out for IFC files")
    settings = ifcopenshell.geom.settings()
    settings.set("use-world-coords", True)  # vertices come out in metres, world coordinates
    elements = []
    for el, shape in _ifc_shapes(f, settings):
        if el.is_a("IfcOpeningElement") or el.is_a("IfcSpatialElement"):
            continue
        v = np.asarray(shape.geometry.verts, float).reshape(-1, 3)
        fc = np.asarray(shape.geometry.faces, int).reshape(-1, 3)
        if len(fc) == 0:
            continue
        kind = "pipe" if any(el.is_a(c) for c in _PIPE_CLASSES) else "wall" if any(el.is_a(c) for c in _WALL_CLASSES) else "other"
        mesh = trimesh.Trimesh(v, fc, process=True)
        elements.append(Element(name=el.Name or el.GlobalId, kind=kind, mesh=mesh, ifc_class=el.is_a(), global_id=el.GlobalId, entity=el))
    return Model(path=path, elements=elements, unit=unit, scale=scale, up=np.array([0.0, 0.0, 1.0]), format="ifc", notes=[f"units: {unit} (IFC project unit)"], ifc=f)


def _ifc_shapes(f, settings):
    """(element, shape) of every product with a body: ifcopenshell's multi-threaded geometry
    iterator (openings already subtracted from their walls)."""
    import multiprocessing

    import ifcopenshell.geom

    it = ifcopenshell.geom.iterator(settings, f, max(1, multiprocessing.cpu_count()))
    if not it.initialize():
        return
    while True:
        shape = it.get()
        yield f.by_id(shape.id), shape
        if not it.next():
            break


# ------------------------------------------------------------------------------ finding the wall


def parse_vector(text: str, n: int, what: str) -> np.ndarray:
    try:
        v = np.array([float(x) for x in text.split(",")])
        assert len(v) == n and np.isfinite(v).all()
    except (ValueError, AssertionError):
        raise BuildingError(f"{what} {text}: expected {n} comma-separated numbers") from None
    return v


def parse_region(text: str) -> tuple[np.ndarray, np.ndarray]:
    lo, sep, hi = text.partition(":")
    if not sep:
        raise BuildingError(f"--region {text}: expected X0,Y0,Z0:X1,Y1,Z1")
    a, b = parse_vector(lo, 3, "--region"), parse_vector(hi, 3, "--region")
    return np.minimum(a, b), np.maximum(a, b)


def _frame(normal, up):
    n = normal / np.linalg.norm(normal)
    u = up - (up @ n) * n
    u /= np.linalg.norm(u)
    return n, u, np.cross(u, n)


def _first_hits(mesh, origins, direction, eps=1e-6):
    """Distance along ``direction`` to the first triangle beyond ``eps`` per ray (inf = none)."""
    origins = np.atleast_2d(origins)
    dirs = np.repeat(np.asarray(direction, float)[None], len(origins), axis=0)
    out = np.full(len(origins), np.inf)
    if mesh is None or len(origins) == 0:
        return out
    loc, ray, _ = mesh.ray.intersects_location(origins, dirs, multiple_hits=True)
    if len(ray):
        d = np.einsum("ij,ij->i", loc - origins[ray], dirs[ray])
        ok = d > eps
        np.minimum.at(out, ray[ok], d[ok])
    return out


def _planes(mesh, faces, up, tol):
    """Groups ``faces`` of ``mesh`` into planes: {(normal key, offset key): face ids}."""
    n = mesh.face_normals[faces]
    d = np.einsum("ij,ij->i", n, mesh.triangles_center[faces])
    keys = np.concatenate([np.round(n * 100).astype(int), np.round(d / tol).astype(int)[:, None]], axis=1)
    uniq, inv = np.unique(keys, axis=0, return_inverse=True)
    return [faces[inv.ravel() == k] for k in range(len(uniq))]


def find_wall(model: Model, h: float, region=None, face_point=None, size=None, ifc_wall: str | None = None) -> WallPatch:
    """The patch on the wall surface selected by ``region`` (lo, hi corners, model units),
    ``face_point`` (+ ``size`` (W, H), model units) or ``ifc_wall`` (a GlobalId), with voxel
    size ``h`` (m). Raises :class:`BuildingError` with one line when there is no wall there."""
    s = model.scale
    where = model.path.name
    if ifc_wall is not None:
        if model.format != "ifc":
            raise BuildingError(f"--ifc-wall {ifc_wall}: {where} is not an IFC file")
        chosen = [i for i, e in enumerate(model.elements) if e.global_id == ifc_wall]
        if not chosen:
            walls = ", ".join(f"{e.global_id} ({e.name})" for e in model.elements if e.kind == "wall") or "none"
            raise BuildingError(f"--ifc-wall {ifc_wall}: no element with this GlobalId in {where} (walls: {walls})")
        if model.elements[chosen[0]].kind != "wall":
            raise BuildingError(f"--ifc-wall {ifc_wall}: {model.elements[chosen[0]].ifc_class} `{model.elements[chosen[0]].name}` is not a wall")
        wall_idx = set(chosen)
    else:
        wall_idx = {i for i, e in enumerate(model.elements) if e.kind == "wall"}
    if not wall_idx:
        kinds = "no IfcWall" if model.format == "ifc" else "no wall parts (every part is named as a pipe, window, door, roof, slab or floor)"
        raise BuildingError(f"{where}: the model has {kinds}")
    mesh, owner = model.combined(elements=wall_idx)
    up = model.up
    vertical = np.nonzero((np.abs(mesh.face_normals @ up) < _VERTICAL_SIN) & (mesh.area_faces > 1e-12))[0]
    if len(vertical) == 0:
        raise BuildingError(f"{where}: no wall: no vertical surface in the model (up = {'xyz'[int(np.argmax(np.abs(up)))]}; see --up-axis)")
    tol = 1e-3  # m: faces within 1 mm of one plane are one surface

    # Candidate planes and the selection rectangle on each.
    cands = []  # (faces, n, u, a, d, rect (a0, a1, u0, u1))
    if region is not None:
        lo, hi = region[0] * s, region[1] * s
        tri = mesh.triangles[vertical]
        touch = np.all(tri.max(axis=1) >= lo - 1e-9, axis=1) & np.all(tri.min(axis=1) <= hi + 1e-9, axis=1)
        faces = vertical[touch]
        if len(faces) == 0:
            raise BuildingError(
                f"--region {_fmt(region[0])}:{_fmt(region[1])}: touches no wall surface of {where} "
                f"(the walls span {_fmt(mesh.bounds[0] / s)}:{_fmt(mesh.bounds[1] / s)} {model.unit})"
            )
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        for pf in _planes(mesh, faces, up, tol):
            n, u, a = _frame(mesh.face_normals[pf].mean(axis=0), up)
            d = float(np.mean(mesh.triangles_center[pf] @ n))
            cn = corners @ n
            if not (cn.min() - tol <= d <= cn.max() + tol):
                continue
            v = mesh.triangles[pf].reshape(-1, 3)
            rect = (max((corners @ a).min(), (v @ a).min()), min((corners @ a).max(), (v @ a).max()),
                    max((corners @ u).min(), (v @ u).min()), min((corners @ u).max(), (v @ u).max()))
            if rect[1] - rect[0] >= h and rect[3] - rect[2] >= h:
                cands.append((pf, n, u, a, d, rect))
        if not cands:
            raise BuildingError(f"--region {_fmt(region[0])}:{_fmt(region[1])}: touches walls of {where} but covers less than one voxel ({h:g} m) of any wall surface")
    elif face_point is not None:
        if size is None:
            raise BuildingError("--face-point needs --size W,H (model units)")
        p = face_point * s
        W, H = size[0] * s, size[1] * s
        import trimesh

        sub = mesh.submesh([vertical], append=True)
        closest, dist, tri_id = trimesh.proximity.closest_point(sub, p[None])
        if dist[0] > 0.25:
            raise BuildingError(f"--face-point {_fmt(face_point)}: no wall surface within 0.25 m of the point in {where} (nearest {dist[0] / s:g} {model.unit} away)")
        f0 = vertical[tri_id[0]]
        n, u, a = _frame(mesh.face_normals[f0], up)
        d = float(mesh.triangles_center[f0] @ n)
        same = vertical[(mesh.face_normals[vertical] @ n > 0.9998) & (np.abs(mesh.triangles_center[vertical] @ n - d) < tol)]
        v = mesh.triangles[same].reshape(-1, 3)
        fa, fu = (v @ a).min(), (v @ a).max()
        ua, ub = (v @ u).min(), (v @ u).max()
        W, H = min(W, fu - fa), min(H, ub - ua)
        ca = float(np.clip(closest[0] @ a, fa + W / 2, fu - W / 2))
        cu = float(np.clip(closest[0] @ u, ua + H / 2, ub - H / 2))
        if W < size[0] * s - 1e-9 or H < size[1] * s - 1e-9:
            cands_note = f"--size {size[0]:g},{size[1]:g} is larger than the wall surface: clipped to {W / s:g},{H / s:g} {model.unit}"
        else:
            cands_note = None
        cands.append((same, n, u, a, d, (ca - W / 2, ca + W / 2, cu - H / 2, cu + H / 2)))
    else:
        if ifc_wall is None:
            raise BuildingError("choose the wall: --region X0,Y0,Z0:X1,Y1,Z1, --face-point X,Y,Z --size W,H, or --ifc-wall GLOBALID")
        for pf in _planes(mesh, vertical, up, tol):
            n, u, a = _frame(mesh.face_normals[pf].mean(axis=0), up)
            d = float(np.mean(mesh.triangles_center[pf] @ n))
            v = mesh.triangles[pf].reshape(-1, 3)
            cands.append((pf, n, u, a, d, ((v @ a).min(), (v @ a).max(), (v @ u).min(), (v @ u).max())))

    # Score: outside the building first, then the covered area of the selection.
    scenery, _ = model.combined(kinds=("wall", "other"))
    best = None
    for pf, n, u, a, d, rect in cands:
        plane = mesh.submesh([pf], append=True)
        ga, gu = np.meshgrid(np.linspace(rect[0], rect[1], 14)[1:-1] if rect[1] - rect[0] > 2 * h else [(rect[0] + rect[1]) / 2],
                             np.linspace(rect[2], rect[3], 14)[1:-1] if rect[3] - rect[2] > 2 * h else [(rect[2] + rect[3]) / 2])
        pts = d * n + ga.ravel()[:, None] * a + gu.ravel()[:, None] * u
        hit = np.abs(_first_hits(plane, pts + n * 0.01, -n, eps=0.0) - 0.01) < 2 * tol
        coverage = float(hit.mean())
        if coverage == 0:
            continue
        on = pts[hit]
        outside = float(np.isinf(_first_hits(scenery, on + n * 2e-3, n, eps=1e-6)).mean()) > 0.5
        area = coverage * (rect[1] - rect[0]) * (rect[3] - rect[2])
        key = (outside, area)
        if best is None or key > best[0]:
            best = (key, pf, n, u, a, d, rect, coverage, on)
    if best is None:
        raise BuildingError(f"{where}: no wall surface in the selection")
    (outside, _), pf, n, u, a, d, rect, coverage, on = best

    # Thickness: rays along the inward normal to the back of the wall element(s).
    elem_ids = sorted({int(i) for i in owner[pf]})
    element_names = [model.elements[i].name for i in elem_ids]
    back_mesh, _ = model.combined(elements=set(elem_ids))
    depth = _first_hits(back_mesh, on - n * 1e-4, -n, eps=1e-5) + 1e-4
    depth = depth[np.isfinite(depth)]
    if len(depth) == 0:
        raise BuildingError(f"{where}: the wall surface has no back face behind it (is the wall a closed solid?)")
    thickness = round(float(np.median(depth)), 6)

    # Snap the rectangle to whole voxels, centred in it.
    nx = int(math.floor((rect[1] - rect[0]) / h + 1e-6))
    ny = int(math.floor((rect[3] - rect[2]) / h + 1e-6))
    if nx < 1 or ny < 1:
        raise BuildingError(f"{where}: the selected wall surface is smaller than one voxel ({h:g} m)")
    W, H = nx * h, ny * h
    a0 = (rect[0] + rect[1] - W) / 2
    u0 = (rect[2] + rect[3] - H) / 2
    origin = np.round(d * n + a0 * a + u0 * u, 9)
    patch = WallPatch(origin=origin, normal=n, up=u, across=a, width=W, height=H, thickness=thickness, h=h,
                      elements=element_names, exterior=outside, coverage=coverage)
    if face_point is not None and cands_note:
        patch.notes.append(cands_note)
    if not outside:
        patch.notes.append("the selected surface faces another part of the building (not the outside)")
    if coverage < 0.98:
        patch.notes.append(f"the wall surface covers {coverage:.0%} of the patch (an opening or an edge): the simulation fills the rest with wall")
    _ifc_layers(model, patch, [model.elements[i] for i in elem_ids])
    _pipes(model, patch)
    _fixed_faces(model, patch)
    return patch


def _fmt(v) -> str:
    return ",".join(f"{x:g}" for x in np.asarray(v, float))


def map_material(name: str, overrides: dict[str, str] | None = None) -> str | None:
    """The deepweather material for a model's material name (None when nothing matches)."""
    from deepweather.simulation import MATERIALS

    overrides = overrides or {}
    for k, v in overrides.items():
        if k.lower() == name.lower():
            return v
    low = name.lower().strip()
    for keys, ours in MATERIAL_KEYWORDS:
        if any(k in low for k in keys):
            return ours
    if low in MATERIALS or low == "masonry":
        return low
    return None


def _ifc_layers(model: Model, patch: WallPatch, owners: list[Element]):
    """IfcMaterialLayerSet(Usage) or IfcMaterialConstituentSet of the wall → ``patch.ifc_layers``
    (exterior first, metres)."""
    if model.format != "ifc" or not owners:
        return
    import ifcopenshell.util.element
    import ifcopenshell.util.placement

    wall = max(owners, key=lambda e: e.mesh.area).entity
    mat = ifcopenshell.util.element.get_material(wall, should_skip_usage=False)
    s = model.scale
    if mat is None:
        patch.notes.append(f"IfcWall `{wall.Name}` has no material: the template's layers are used")
        return
    layers = None
    if mat.is_a("IfcMaterialLayerSetUsage") or mat.is_a("IfcMaterialLayerSet"):
        lset = mat.ForLayerSet if mat.is_a("IfcMaterialLayerSetUsage") else mat
        layers = [((ly.Material.Name if ly.Material else ly.Name) or "unnamed", float(ly.LayerThickness) * s) for ly in lset.MaterialLayers]
        # The stack runs from the reference line along ±(local axis); put the exterior first.
        axis, sense = "AXIS2", "POSITIVE"
        if mat.is_a("IfcMaterialLayerSetUsage"):
            axis, sense = mat.LayerSetDirection, mat.DirectionSense
        m = ifcopenshell.util.placement.get_local_placement(wall.ObjectPlacement)
        stack = m[:3, {"AXIS1": 0, "AXIS2": 1, "AXIS3": 2}[axis]] * (1 if sense == "POSITIVE" else -1)
        if stack @ patch.normal > 0:
            layers.reverse()
        patch.layer_source = f"IFC IfcMaterialLayerSet `{lset.LayerSetName or ''}` of `{wall.Name}`"
    elif mat.is_a("IfcMaterialConstituentSet"):
        cons = list(mat.MaterialConstituents or [])
        fr = [c.Fraction for c in cons]
        if cons and all(x is not None for x in fr) and sum(fr) > 0:
            layers = [(c.Material.Name, patch.thickness * c.Fraction / sum(fr)) for c in cons]
        elif cons:
            layers = [(c.Material.Name, patch.thickness / len(cons)) for c in cons]
            patch.notes.append("IfcMaterialConstituentSet without fractions: constituents split the thickness equally")
        patch.layer_source = f"IFC IfcMaterialConstituentSet of `{wall.Name}` (in the order listed)"
    elif mat.is_a("IfcMaterial"):
        layers = [(mat.Name, patch.thickness)]
        patch.layer_source = f"IFC IfcMaterial of `{wall.Name}`"
    if not layers:
        patch.notes.append(f"IfcWall `{wall.Name}` has no layer information ({mat.is_a()}): the template's layers are used")
        return
    patch.ifc_layers = layers
    total = sum(t for _, t in layers)
    if abs(total - patch.thickness) > patch.h:
        patch.notes.append(f"the IFC layers add up to {total:g} m, the geometry is {patch.thickness:g} m thick: using the layers' {max(total, patch.thickness):g} m")
    patch.thickness = max(patch.thickness, total)


def _pipes(model: Model, patch: WallPatch):
    """Pipe elements crossing the patch → pipe inserts (``patch.pipes``)."""
    h = patch.h
    for e in model.elements:
        if e.kind != "pipe":
            continue
        v = patch.to_local(e.mesh.vertices)
        c = v.mean(axis=0)
        w, vecs = np.linalg.eigh(np.cov((v - c).T))
        d = vecs[:, np.argmax(w)]
        if abs(d[0]) > 0.985:
            axis, along, cross = "x", 0, (1, 2)
            length = patch.width
        elif abs(d[1]) > 0.985:
            axis, along, cross = "y", 1, (0, 2)
            length = patch.height
        else:
            if _overlaps(v, patch):
                patch.notes.append(f"pipe `{e.name}` crosses the patch but not parallel to the wall surface: left out")
            continue
        lo, hi = v[:, along].min(), v[:, along].max()
        ext = v[:, cross].max(axis=0) - v[:, cross].min(axis=0)
        od = float(ext.mean())
        prof_r, wall_t = _pipe_profile(e, model.scale)
        if prof_r:
            od = 2 * prof_r
        ctr = (v[:, cross].max(axis=0) + v[:, cross].min(axis=0)) / 2
        r = od / 2
        inside = (hi > 0 and lo < length and ctr[0] - r >= -1e-9 and ctr[0] + r <= (patch.height if axis == "x" else patch.width) + 1e-9
                  and ctr[1] - r >= -1e-9 and ctr[1] + r <= patch.thickness + 1e-9)
        if not inside:
            if _overlaps(v, patch):
                patch.notes.append(f"pipe `{e.name}` reaches into the patch but does not lie inside it: left out")
            continue
        if od < h:
            patch.notes.append(f"pipe `{e.name}` ({od:g} m) is thinner than a voxel: left out")
            continue
        wall_t = float(np.clip(wall_t if wall_t else od / 8, h / 2, od / 2))
        mat = "iron"
        if e.entity is not None:
            import ifcopenshell.util.element

            m = ifcopenshell.util.element.get_material(e.entity)
            if m is not None and getattr(m, "Name", None) and "lead" in m.Name.lower():
                mat = "lead"
        elif "lead" in e.name.lower():
            mat = "lead"
        pos = [float(np.clip(ctr[0], r, (patch.height if axis == "x" else patch.width) - r)), float(np.clip(ctr[1], r, patch.thickness - r))]
        patch.pipes.append({"kind": "pipe", "material": mat, "axis": axis, "outer_diameter": round(od, 6), "wall_thickness": round(wall_t, 6),
                            "position": [round(x, 6) for x in pos], "element": e.name})
        if lo > h or hi < length - h:
            patch.notes.append(f"pipe `{e.name}` ends inside the patch: the insert runs across the whole patch")


def _overlaps(v_local, patch):
    lo, hi = v_local.min(axis=0), v_local.max(axis=0)
    return bool(np.all(hi > 0) and lo[0] < patch.width and lo[1] < patch.height and lo[2] < patch.thickness)


def _pipe_profile(e: Element, scale: float) -> tuple[float | None, float | None]:
    """(outer radius, wall thickness) in m from an IFC pipe's swept circle profile, if any."""
    if e.entity is None or e.entity.Representation is None:
        return None, None
    for rep in e.entity.Representation.Representations:
        for item in rep.Items:
            prof = getattr(item, "SweptArea", None)
            if prof is not None and prof.is_a("IfcCircleHollowProfileDef"):
                return float(prof.Radius) * scale, float(prof.WallThickness) * scale
            if prof is not None and prof.is_a("IfcCircleProfileDef"):
                return float(prof.Radius) * scale, None
    return None, None


def _fixed_faces(model: Model, patch: WallPatch):
    """The patch faces that touch the rest of the building: a point one voxel outside each side
    (at half depth) inside another solid element means the patch is joined there."""
    solids = [e.mesh for e in model.elements if e.kind != "pipe"]
    h, W, H, T = patch.h, patch.width, patch.height, patch.thickness
    o, a, u, n = patch.origin, patch.across, patch.up, patch.normal
    mid = -n * T / 2
    sides = {
        "left": [o + mid - a * h + u * y for y in np.linspace(0.2, 0.8, 3) * H],
        "right": [o + mid + a * (W + h) + u * y for y in np.linspace(0.2, 0.8, 3) * H],
        "bottom": [o + mid - u * h + a * x for x in np.linspace(0.2, 0.8, 3) * W],
        "top": [o + mid + u * (H + h) + a * x for x in np.linspace(0.2, 0.8, 3) * W],
        "back": [o - n * (T + h) + a * x + u * y for x in np.linspace(0.3, 0.7, 2) * W for y in np.linspace(0.3, 0.7, 2) * H],
    }
    fixed = []
    for side, pts in sides.items():
        pts = np.array(pts)
        inside = np.zeros(len(pts), bool)
        for m in solids:
            near = np.all((pts >= m.bounds[0] - 1e-9) & (pts <= m.bounds[1] + 1e-9), axis=1)
            if not near.any():
                continue
            inside[near] |= m.contains(pts[near]) if m.is_watertight else True
        if inside.mean() > 0.5:
            fixed.append(side)
    if not fixed:
        fixed = ["back"]
        patch.notes.append("the patch touches no other part of the building: its back face is fixed")
    patch.fixed = fixed


# ------------------------------------------------------------------------------------- the scene


def scene_for(patch: WallPatch, template: str, sets=(), material_map: dict[str, str] | None = None):
    """The template scene placed on the patch: (Scene, overrides applied)."""
    from deepweather.scene import Scene, _toml_value

    base = Scene.load(template, [("patch.h", repr(patch.h))])
    t_layers = json.loads(base.to_json())["layers"]
    T = patch.thickness
    if patch.ifc_layers is not None:
        layers = []
        for i, (name, t) in enumerate(patch.ifc_layers):
            ours = map_material(name, material_map)
            if ours is None:
                raise BuildingError(f"IFC layer {i} `{name}` matches no deepweather material; map it with --material '{name}=lime_plaster' (or brick, masonry, concrete, ...)")
            layers.append((ours, t))
    else:
        layers, left = [], T
        for ly in t_layers:
            t = min(float(ly["thickness"]), left)
            if t >= patch.h / 2:
                layers.append((ly["material"], t))
            left -= t
            if left < patch.h / 2:
                break
        if layers and left >= patch.h / 2:
            layers[-1] = (layers[-1][0], layers[-1][1] + left)  # the last layer runs to the back face
        patch.layer_source = f"template `{template}` (no layer information in the model)"
    patch.layers = layers
    layer_toml = "[" + ", ".join(f'{{material = "{m}", thickness = {t!r}}}' for m, t in layers) + "]"
    ov = [
        ("patch.h", repr(patch.h)),
        ("patch.size", _toml_value([patch.width, patch.height, T])),
        ("patch.origin", _toml_value([float(x) for x in patch.origin])),
        ("patch.normal", _toml_value([float(x) for x in patch.normal])),
        ("patch.up", _toml_value([float(x) for x in patch.up])),
        ("layers", layer_toml),
        ("boundary.fixed", _toml_value(patch.fixed)),
    ]
    if patch.pipes:
        ins = []
        for p in patch.pipes:
            ins.append("{" + ", ".join(f"{k} = {_toml_value(v)}" for k, v in p.items() if k != "element") + "}")
        ov.append(("inserts", "[" + ", ".join(ins) + "]"))
    ov += list(sets)
    scene = Scene.load(template, ov)
    _sync(patch, scene, [k for k, _ in sets])
    return scene, ov


def _sync(patch: WallPatch, scene, user_keys):
    """Takes back what the user's ``--set`` changed (placement, size, layers), so that the
    cut-out follows the patch the run simulates: width/height are the lattice's extent."""
    resolved = json.loads(scene.to_json())
    p = resolved["patch"]
    nx, ny, _, _ = scene.lattice_dims
    patch.h = float(p["h"])
    patch.width, patch.height, patch.thickness = nx * patch.h, ny * patch.h, float(p["size"][2])
    patch.origin = np.array(p["origin"], float)
    patch.normal, patch.up, patch.across = _frame(np.array(p["normal"], float), np.array(p["up"], float))
    patch.layers = [(ly["material"], float(ly["thickness"])) for ly in resolved["layers"]]
    if any(k == "layers" or k.startswith("layers.") for k in user_keys):
        patch.layer_source = "--set layers"
    patch.fixed = list(resolved["boundary"]["fixed"])


# ------------------------------------------------------------------------------ building output


def cut_building(model: Model, patch: WallPatch):
    """The model with the patch box removed, as a trimesh.Scene in the model's own units:
    a boolean difference (manifold3d) for closed elements, else the faces sliced by the box's
    six planes (open edges at the cut, covered by the patch's side faces)."""
    import trimesh

    eps = 1e-5
    box_t = patch.matrix() @ trimesh.transformations.translation_matrix([patch.width / 2, patch.height / 2, -patch.thickness / 2])
    box = trimesh.creation.box(extents=[patch.width, patch.height, patch.thickness + 2 * eps], transform=box_t)
    planes = [(patch.origin, -patch.across), (patch.origin + patch.width * patch.across, patch.across),
              (patch.origin, -patch.up), (patch.origin + patch.height * patch.up, patch.up),
              (patch.origin + eps * patch.normal, patch.normal),
              (patch.origin - (patch.thickness + eps) * patch.normal, -patch.normal)]
    lo, hi = box.bounds
    scene = trimesh.Scene()
    for e in model.elements:
        m = e.mesh
        if np.all(m.bounds[1] > lo) and np.all(m.bounds[0] < hi):
            m = _difference(m, box, planes)
        if m is None or len(m.faces) == 0:
            continue
        m = m.copy()
        m.apply_scale(1.0 / model.scale)
        mat = e.material
        if mat is None:
            mat = trimesh.visual.material.PBRMaterial(name=e.kind, baseColorFactor=[200, 190, 175, 255] if e.kind == "wall" else [150, 150, 150, 255])
        m.visual = trimesh.visual.TextureVisuals(material=mat)
        scene.add_geometry(m, geom_name=f"building/{e.name}", node_name=f"building/{e.name}")
    return scene


def _difference(m, box, planes):
    import trimesh

    if m.is_volume:
        try:
            out = trimesh.boolean.difference([m, box], engine="manifold")
            if out is not None:
                return out
        except Exception:  # noqa: BLE001 — no engine: slice instead
            pass
    parts, rest = [], m
    for origin, outward in planes:
        if rest is None or len(rest.faces) == 0:
            break
        part = trimesh.intersections.slice_mesh_plane(rest, outward, origin)
        if part is not None and len(part.faces):
            parts.append(part)
        rest = trimesh.intersections.slice_mesh_plane(rest, -outward, origin)
    return trimesh.util.concatenate(parts) if parts else None


def write_building_glbs(model: Model, patch: WallPatch, out: Path, frames: list[str]) -> list[str]:
    """``DIR/building/NNNNNN.glb`` for every ``frames/NNNNNN.glb``; returns the paths written."""
    import trimesh

    out = Path(out)
    cut = cut_building(model, patch)
    to_model = np.diag([1 / model.scale] * 3 + [1.0]) @ patch.matrix()
    (out / "building").mkdir(parents=True, exist_ok=True)
    # Every GLB of one snapshot (frames/NNNNNN.glb, and e.g. frames/NNNNNN_smooth.glb) goes
    # into that snapshot's building GLB.
    steps: dict[str, list[str]] = {}
    for rel in frames:
        stem = Path(rel).stem
        if rel.endswith(".glb") and stem[:6].isdigit():
            steps.setdefault(stem[:6], []).append(rel)
    written = []
    for step, rels in steps.items():
        scene = cut.copy()
        for rel in rels:
            suffix = Path(rel).stem[6:].lstrip("_")
            frame = trimesh.load(out / rel, force="scene")
            for node in frame.graph.nodes_geometry:
                transform, gname = frame.graph[node]
                g = frame.geometry[gname].copy()
                g.apply_transform(to_model @ transform)
                name = getattr(getattr(g.visual, "material", None), "name", None) or gname
                name = f"patch/{suffix}/{name}" if suffix else f"patch/{name}"
                scene.add_geometry(g, geom_name=name, node_name=name)
        scene.metadata["extras"] = {"axes": f"the model's own axes and unit ({model.unit})", "patch_origin_m": patch.origin.tolist()}
        p = out / "building" / f"{step}.glb"
        scene.export(p)
        written.append(str(p.relative_to(out)))
    return written


# ------------------------------------------------------------------------------- the whole thing


def weather_building(model_path, out, region=None, face_point=None, size=None, ifc_wall=None, template="plaster-on-brick",
                     units=None, up_axis=None, material_map=None, sets=(), steps=None, seed=None, threads=None,
                     progress=True, console=None) -> dict:
    """The ``building`` command: load, find the wall, build the scene, run, write building GLBs.
    Coordinates of ``region``, ``face_point`` and ``size`` are in model units. Returns a
    report (also written to ``DIR/building.json``). Nothing is written when the wall is not found."""
    from rich.console import Console

    from deepweather.run import run
    from deepweather.scene import Scene

    if region is None and face_point is None and ifc_wall is None:
        raise BuildingError("choose the wall: --region X0,Y0,Z0:X1,Y1,Z1, --face-point X,Y,Z --size W,H, or --ifc-wall GLOBALID")
    console = console or Console(stderr=True)
    say = (lambda m: console.print(m, highlight=False, soft_wrap=True)) if progress else (lambda m: None)
    t = {}
    t0 = time.perf_counter()
    import trimesh  # noqa: F401 — imported here so that load_s is the loading alone

    if Path(model_path).suffix.lower() == ".ifc":
        import ifcopenshell.geom  # noqa: F401
    t["import_s"] = time.perf_counter() - t0
    h = Scene.load(template, list(sets)).h  # --set patch.h=... applies to the search too
    t0 = time.perf_counter()
    model = load_model(model_path, units=units, up_axis=up_axis)
    t["load_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    patch = find_wall(model, h, region=region, face_point=face_point, size=size, ifc_wall=ifc_wall)
    t["find_wall_s"] = time.perf_counter() - t0
    scene, overrides = scene_for(patch, template, sets, material_map)
    # Reported only now, so that a selection without a wall is a single line on stderr.
    say(f"loaded {model.path.name}: {len(model.elements)} elements, {model.notes[0]} ({t['load_s']:.2f} s)")
    say(f"wall {', '.join(patch.elements) or '?'}: patch {patch.width:g} × {patch.height:g} m, {patch.thickness:g} m thick, "
        f"origin {_fmt(np.round(patch.origin / model.scale, 6))} {model.unit}, normal {_fmt(np.round(patch.normal, 4))} ({t['find_wall_s']:.2f} s)")
    say(f"layers from {patch.layer_source}: " + ", ".join(f"{m} {th * 1000:g} mm" for m, th in patch.layers))
    for p in patch.pipes:
        say(f"pipe insert from `{p['element']}`: {p['material']} along {p['axis']}, Ø {p['outer_diameter'] * 1000:g} mm at {_fmt(np.round(p['position'], 4))} m")
    say(f"fixed faces: {', '.join(patch.fixed)}")
    for note in patch.notes:
        say(f"note: {note}")
    summary = run(scene, out, steps=steps, seed=seed, threads=threads, progress=progress, console=console)
    t["generate_s"] = summary["generate_s"]
    t["run_s"] = summary["wall_s"] - summary["generate_s"]
    t0 = time.perf_counter()
    written = write_building_glbs(model, patch, Path(out), summary["frames"])
    t["building_glb_s"] = time.perf_counter() - t0
    report = {
        "model": str(model.path),
        "format": model.format,
        "unit": model.unit,
        "metres_per_unit": model.scale,
        "patch": patch.summary(),
        "overrides": overrides,
        "building_frames": written,
        "timings_s": t,
        "summary": {k: summary[k] for k in ("steps", "simulated_time_s", "voxels_initial", "digest")},
    }
    (Path(out) / "building.json").write_text(json.dumps(report, indent=2) + "\n")
    return report


# ----------------------------------------------------------------------------- the command line


def command(
    model: Optional[Path] = typer.Argument(None, help="A building model: .obj, .glb/.gltf or .ifc."),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="Output folder."),
    region: Optional[str] = typer.Option(None, "--region", metavar="X0,Y0,Z0:X1,Y1,Z1", help="Box around the wall area to weather (model units)."),
    face_point: Optional[str] = typer.Option(None, "--face-point", metavar="X,Y,Z", help="A point on the wall surface (model units); with --size."),
    size: Optional[str] = typer.Option(None, "--size", metavar="W,H", help="Patch width and height around --face-point (model units)."),
    ifc_wall: Optional[str] = typer.Option(None, "--ifc-wall", metavar="GLOBALID", help="An IfcWall by GlobalId (its whole exterior face, or the part in --region / --face-point)."),
    scene: str = typer.Option("plaster-on-brick", "--scene", help="Template scene file or preset: climate, materials, h, layers when the model has none."),
    units: Optional[str] = typer.Option(None, "--units", help="Length unit of an OBJ/glTF model: m, cm, mm, ft, in (default m; IFC files carry their own)."),
    up_axis: Optional[str] = typer.Option(None, "--up-axis", help="The model's up axis x, y or z (default y for OBJ/glTF, z for IFC)."),
    material: Optional[List[str]] = typer.Option(None, "--material", metavar="NAME=OURS", help="Map a model material name to a deepweather material (repeatable)."),
    steps: Optional[int] = typer.Option(None, "--steps", min=0, help="Steps to run (default: the scene's simulation.steps)."),
    seed: Optional[int] = typer.Option(None, "--seed", min=0, help="Seed (default: the scene's simulation.seed)."),
    threads: Optional[int] = typer.Option(None, "--threads", min=0, help="Worker threads (0 = all cores)."),
    set_: Optional[List[str]] = typer.Option(None, "--set", metavar="KEY=VALUE", help="Override a scene field by its dotted key path, e.g. simulation.dt=0.5 (repeatable)."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress output."),
    make_example: Optional[Path] = typer.Option(None, "--make-example", metavar="FILE", help="Write the test house (.glb/.gltf/.obj, or .ifc) to FILE and exit."),
):
    """Weather a region of a building model (OBJ/glTF or IFC): DIR/building/NNNNNN.glb per snapshot."""
    from deepweather.cli import err_console, fail, out_console
    from deepweather.scene import parse_overrides

    if make_example is not None:
        from deepweather.testmodels import make_example as make

        try:
            path = make(make_example, unit=units or "m")
        except (ValueError, KeyError) as e:
            fail(f"--make-example {make_example}: {e}")
        walls = ""
        if path.suffix.lower() == ".ifc":
            from deepweather.testmodels import ifc_wall_ids

            walls = " (walls: " + ", ".join(f"{k} {v}" for k, v in ifc_wall_ids(path).items()) + ")"
        out_console.print(f"wrote {path}{walls}", highlight=False, soft_wrap=True)
        return
    if model is None or out is None:
        fail("give a MODEL and --out DIR (or --make-example FILE)")
    if sum(x is not None for x in (region, face_point)) > 1:
        fail("give one of --region and --face-point")
    mapping = {}
    for item in material or ():
        k, sep, v = item.partition("=")
        if not sep:
            fail(f"--material {item}: expected NAME=OURS, e.g. 'Gypsum board=lime_plaster'")
        mapping[k.strip()] = v.strip()
    report = weather_building(
        model, out,
        region=parse_region(region) if region else None,
        face_point=parse_vector(face_point, 3, "--face-point") if face_point else None,
        size=parse_vector(size, 2, "--size") if size else None,
        ifc_wall=ifc_wall, template=scene, units=units, up_axis=up_axis, material_map=mapping,
        sets=parse_overrides(set_), steps=steps, seed=seed, threads=threads, progress=not quiet, console=err_console,
    )
    t = report["timings_s"]
    out_console.print(
        "import {import_s:.2f} s, load {load_s:.2f} s, find wall {find_wall_s:.2f} s, generate {generate_s:.2f} s, run {run_s:.2f} s, building GLB {building_glb_s:.2f} s".format(**t),
        highlight=False,
        soft_wrap=True,
    )
    out_console.print(f"results in {Path(out).resolve()} (building/NNNNNN.glb, building.json)", highlight=False)


__all__ = ["BuildingError", "MATERIAL_KEYWORDS", "UNIT_SCALE", "Model", "WallPatch", "load_model", "find_wall", "map_material",
           "scene_for", "cut_building", "write_building_glbs", "weather_building", "parse_region", "parse_vector", "command"]
