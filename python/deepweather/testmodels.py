"""Small building models made by code, for tests, examples and the README (never downloaded).

- :func:`make_house` — a small house as a mesh (``.glb``, ``.gltf`` or ``.obj``): four walls
  0.3 m thick and 2.7 m high on a 4 × 3 m footprint, a floor slab, a flat roof, a window in
  the front wall, a heating pipe running inside the front wall and a downpipe in front of it.
  glTF convention: Y-up, metres; the front wall's exterior face is the plane z = 3 facing +Z.
  ``unit`` writes the same house in centimetres, millimetres, feet or inches instead.
- :func:`make_ifc_house` — the same kind of house as IFC4 (authored with ``ifcopenshell.api``):
  project in millimetres, site, building, storey, four ``IfcWall`` with an
  ``IfcMaterialLayerSetUsage`` of cement render / brick / gypsum plaster (20 + 240 + 15 mm,
  exterior first), and an ``IfcPipeSegment`` (iron, 50 mm, hollow) inside the front wall.
  IFC convention: Z-up; the front wall's exterior face is the plane y = 0 facing −Y.
- :func:`make_slab` — a model with no wall at all (a ground slab), for error paths.

Python::

    from deepweather.testmodels import make_house
    make_house("house.glb")

or ``deepweather building --make-example house.glb`` (``.obj``/``.ifc`` likewise).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

#: Metres per unit of the length units a model may be written in.
UNIT_SCALE = {"m": 1.0, "cm": 0.01, "mm": 0.001, "ft": 0.3048, "in": 0.0254}

#: The test house, metres (glTF axes: x across the front, y up, z towards the street).
HOUSE = {
    "footprint": (4.0, 3.0),
    "wall_thickness": 0.3,
    "wall_height": 2.7,
    "window": (2.4, 3.4, 1.0, 2.0),  # x0, x1, y0, y1 in the front wall
    "heating_pipe": {"y": 0.5, "depth": 0.12, "radius": 0.02, "x": (0.35, 2.3)},
    "downpipe": {"x": 0.25, "radius": 0.04, "offset": 0.06},
}

_COLOURS = {
    "wall": (0.85, 0.72, 0.52, 1.0),
    "slab": (0.55, 0.55, 0.55, 1.0),
    "roof": (0.45, 0.30, 0.25, 1.0),
    "window": (0.55, 0.75, 0.90, 1.0),
    "pipe": (0.35, 0.35, 0.40, 1.0),
}


def _box(lo, hi):
    import trimesh

    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return trimesh.creation.box(extents=hi - lo, transform=trimesh.transformations.translation_matrix((lo + hi) / 2))


def _cylinder(radius, p0, p1, sections=24):
    import trimesh

    return trimesh.creation.cylinder(radius=radius, segment=np.array([p0, p1], float), sections=sections)


def _front_wall():
    """The front wall with its window opening (a boolean difference when manifold3d is there,
    four boxes around the opening otherwise)."""
    import trimesh

    W, D = HOUSE["footprint"]
    t, H = HOUSE["wall_thickness"], HOUSE["wall_height"]
    x0, x1, y0, y1 = HOUSE["window"]
    z0, z1 = D - t, D
    try:
        wall = _box((0, 0, z0), (W, H, z1))
        hole = _box((x0, 0 + y0, z0 - 0.01), (x1, y1, z1 + 0.01))
        out = trimesh.boolean.difference([wall, hole], engine="manifold")
        if out.is_volume:
            return out
    except Exception:  # noqa: BLE001 — no boolean engine: build it from boxes
        pass
    return trimesh.util.concatenate([
        _box((0, 0, z0), (x0, H, z1)),
        _box((x1, 0, z0), (W, H, z1)),
        _box((x0, 0, z0), (x1, y0, z1)),
        _box((x0, y1, z0), (x1, H, z1)),
    ])


def house_meshes() -> dict:
    """The house's parts as ``{name: trimesh.Trimesh}``, metres, glTF axes."""
    W, D = HOUSE["footprint"]
    t, H = HOUSE["wall_thickness"], HOUSE["wall_height"]
    x0, x1, y0, y1 = HOUSE["window"]
    hp, dp = HOUSE["heating_pipe"], HOUSE["downpipe"]
    parts = {
        "slab": _box((-0.3, -0.2, -0.3), (W + 0.3, 0.0, D + 0.3)),
        "wall_front": _front_wall(),
        "wall_back": _box((0, 0, 0), (W, H, t)),
        "wall_left": _box((0, 0, t), (t, H, D - t)),
        "wall_right": _box((W - t, 0, t), (W, H, D - t)),
        "roof": _box((-0.15, H, -0.15), (W + 0.15, H + 0.2, D + 0.15)),
        "window": _box((x0, y0, D - t / 2 - 0.01), (x1, y1, D - t / 2 + 0.01)),
        "pipe_heating": _cylinder(hp["radius"], (hp["x"][0], hp["y"], D - hp["depth"]), (hp["x"][1], hp["y"], D - hp["depth"])),
        "pipe_downpipe": _cylinder(dp["radius"], (dp["x"], 0.0, D + dp["offset"]), (dp["x"], H, D + dp["offset"])),
    }
    return parts


def _material(name):
    import trimesh

    key = name.split("_")[0]
    c = _COLOURS.get(key, (0.7, 0.7, 0.7, 1.0))
    return trimesh.visual.material.PBRMaterial(name=key, baseColorFactor=[int(round(255 * v)) for v in c], metallicFactor=0.0, roughnessFactor=0.9)


def make_house(path: str | Path, unit: str = "m") -> Path:
    """Writes the test house to ``path`` (``.glb``, ``.gltf`` or ``.obj``) in ``unit``."""
    import trimesh

    path = Path(path)
    scale = 1.0 / UNIT_SCALE[unit]
    scene = trimesh.Scene()
    for name, mesh in house_meshes().items():
        m = mesh.copy()
        m.apply_scale(scale)
        m.visual = trimesh.visual.TextureVisuals(material=_material(name))
        scene.add_geometry(m, geom_name=name, node_name=name)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".obj":
        # One `o NAME` block per part, so that the loader sees elements.
        lines = [f"# deepweather test house, {unit}, Y-up\n"]
        base = 1
        for name, geom in scene.geometry.items():
            lines.append(f"o {name}\n")
            lines += [f"v {x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in geom.vertices]
            lines += [f"f {a + base} {b + base} {c + base}\n" for a, b, c in geom.faces]
            base += len(geom.vertices)
        path.write_text("".join(lines))
    else:
        scene.export(path)
    return path


def make_slab(path: str | Path) -> Path:
    """A model without walls: one ground slab 4 × 3 × 0.2 m (glTF axes)."""
    import trimesh

    path = Path(path)
    scene = trimesh.Scene()
    scene.add_geometry(_box((0, -0.2, 0), (4, 0, 3)), geom_name="slab", node_name="slab")
    scene.export(path)
    return path


#: Layers of the IFC house's walls, exterior first: (IFC material name, thickness in mm).
IFC_LAYERS = [("Cement render", 20.0), ("Brick", 240.0), ("Gypsum plaster", 15.0)]
#: The IFC house's pipe: centre 140 mm behind the exterior face, 1 m above the floor, along x.
IFC_PIPE = {"radius_mm": 25.0, "wall_mm": 5.0, "y": 0.14, "z": 1.0, "x": (0.4, 3.6)}


def make_ifc_house(path: str | Path) -> Path:
    """Writes the IFC4 test house (millimetres, Z-up) to ``path``; returns the path.

    Walls are named "Front wall", "Back wall", "Left wall", "Right wall"; their GlobalIds
    are random: look them up with :func:`ifc_wall_ids`."""
    import ifcopenshell
    from ifcopenshell.api import aggregate, context, geometry, material, profile, root, spatial, unit

    path = Path(path)
    f = ifcopenshell.file(schema="IFC4")
    project = root.create_entity(f, ifc_class="IfcProject", name="deepweather test house")
    unit.assign_unit(f)  # millimetres
    model = context.add_context(f, context_type="Model")
    body = context.add_context(f, context_type="Model", context_identifier="Body", target_view="MODEL_VIEW", parent=model)
    site = root.create_entity(f, ifc_class="IfcSite", name="Site")
    building = root.create_entity(f, ifc_class="IfcBuilding", name="House")
    storey = root.create_entity(f, ifc_class="IfcBuildingStorey", name="Ground floor")
    aggregate.assign_object(f, relating_object=project, products=[site])
    aggregate.assign_object(f, relating_object=site, products=[building])
    aggregate.assign_object(f, relating_object=building, products=[storey])

    layer_set = material.add_material_set(f, name="Rendered brick wall", set_type="IfcMaterialLayerSet")
    for name, mm in IFC_LAYERS:
        layer = material.add_layer(f, layer_set=layer_set, material=material.add_material(f, name=name))
        layer.LayerThickness = mm
    t = sum(mm for _, mm in IFC_LAYERS) / 1000.0
    W, D, H = 4.0, 3.0, 2.7

    def placement(origin, x_axis, y_axis):
        return placement_matrix(origin, x_axis, y_axis, (0, 0, 1))

    # Layers run along the wall's local +y from its reference line; the first layer is on the
    # street side of every wall (local y points into the house).
    walls = [
        ("Front wall", W, placement((0, 0, 0), (1, 0, 0), (0, 1, 0))),
        ("Back wall", W, placement((W, D, 0), (-1, 0, 0), (0, -1, 0))),
        ("Left wall", D - 2 * t, placement((0, D - t, 0), (0, -1, 0), (1, 0, 0))),
        ("Right wall", D - 2 * t, placement((W, t, 0), (0, 1, 0), (-1, 0, 0))),
    ]
    for name, length, m in walls:
        wall = root.create_entity(f, ifc_class="IfcWall", name=name)
        spatial.assign_container(f, relating_structure=storey, products=[wall])
        material.assign_material(f, products=[wall], type="IfcMaterialLayerSetUsage", material=layer_set)
        rep = geometry.add_wall_representation(f, context=body, length=length, height=H, thickness=t)
        geometry.assign_representation(f, product=wall, representation=rep)
        geometry.edit_object_placement(f, product=wall, matrix=m)

    pipe = root.create_entity(f, ifc_class="IfcPipeSegment", name="Heating pipe")
    spatial.assign_container(f, relating_structure=storey, products=[pipe])
    material.assign_material(f, products=[pipe], type="IfcMaterial", material=material.add_material(f, name="Steel"))
    prof = profile.add_parameterized_profile(f, ifc_class="IfcCircleHollowProfileDef")
    prof.Radius = IFC_PIPE["radius_mm"]
    prof.WallThickness = IFC_PIPE["wall_mm"]
    x0, x1 = IFC_PIPE["x"]
    rep = geometry.add_profile_representation(f, context=body, profile=prof, depth=x1 - x0)
    geometry.assign_representation(f, product=pipe, representation=rep)
    # The profile is extruded along local z: point it along world +x.
    geometry.edit_object_placement(f, product=pipe, matrix=placement_matrix((x0, IFC_PIPE["y"], IFC_PIPE["z"]), (0, 0, -1), (0, 1, 0), (1, 0, 0)))

    path.parent.mkdir(parents=True, exist_ok=True)
    f.write(str(path))
    return path


def placement_matrix(origin, x_axis, y_axis, z_axis) -> np.ndarray:
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x_axis, y_axis, z_axis, origin
    return m


def ifc_wall_ids(path: str | Path) -> dict[str, str]:
    """``{wall name: GlobalId}`` of the IfcWall elements in an IFC file."""
    import ifcopenshell

    f = ifcopenshell.open(str(path))
    return {w.Name: w.GlobalId for w in f.by_type("IfcWall")}


def make_example(path: str | Path, unit: str = "m") -> Path:
    """The example for a file name: ``.ifc`` → :func:`make_ifc_house`, else :func:`make_house`."""
    path = Path(path)
    if path.suffix.lower() == ".ifc":
        return make_ifc_house(path)
    if path.suffix.lower() not in {".glb", ".gltf", ".obj"}:
        raise ValueError(f"{path}: choose .glb, .gltf, .obj or .ifc")
    return make_house(path, unit=unit)
