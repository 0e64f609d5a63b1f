"""The run as one animation (``simulation.animate_falls``): ``DIR/animation.glb`` (glTF 2.0) and
``DIR/animation.usdc`` (USD, through usd-core).

Timeline (seconds of playback). Simulation step ``s`` plays at ``a(s) = lead_in_s + s ·
falls.seconds_per_step``: weathering is compressed, falls play in real time (the rapier world
of ``fall_dynamics.rs`` runs on this clock). ``lead_in_s`` is one snapshot interval: the intact
wall (snapshot 0) is shown from 0 to ``lead_in_s``. After it, the wall of snapshot ``i`` is
shown while the run goes from snapshot ``i − 1`` to ``i`` (so it already lacks the pieces that
fall in that interval); those pieces are separate nodes, visible in their sockets from
``a(s_{i−1})``, that fall at their fall time ``a(step + 1)`` and move with translation and
rotation keys until they rest on the ground. Growth and rust therefore appear up to one
snapshot interval early; nothing is ever shown twice or missing.

glTF: wall frames are nodes switched with STEP scale keys (0 = hidden, 1 = shown), pieces are
nodes with LINEAR translation/rotation keys (and a STEP scale key for when they appear), all in
one animation ``run``; Y-up, metres, exterior face +Z (patch z ↦ −z). USD: the same prims,
``visibility`` time samples (and a 0/1 ``xformOp:scale`` for importers that ignore animated
visibility) for the wall frames, ``xformOp:translate``/``xformOp:orient`` time samples for the
pieces, 24 time codes per second (Blender's default frame rate), up axis Y, metres.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np

from deepweather import _core

MAGIC = 0x46546C67


def read_glb(path: str | Path) -> list[tuple[str, np.ndarray, np.ndarray | None, np.ndarray]]:
    """(material name, positions (N, 3), normals (N, 3) or None, triangle indices (M,)) of each
    primitive of a GLB written by deepweather."""
    data = Path(path).read_bytes()
    magic, _version, _length = struct.unpack_from("<III", data, 0)
    if magic != MAGIC:
        raise ValueError(f"{path}: not a GLB file")
    jlen, _ = struct.unpack_from("<II", data, 12)
    doc = json.loads(data[20 : 20 + jlen])
    off = 20 + jlen
    bin_ = b""
    if off < len(data):
        blen, _ = struct.unpack_from("<II", data, off)
        bin_ = data[off + 8 : off + 8 + blen]
    comps = {5126: (np.float32, 4), 5125: (np.uint32, 4), 5123: (np.uint16, 2)}
    sizes = {"SCALAR": 1, "VEC3": 3, "VEC4": 4}

    def acc(i):
        a = doc["accessors"][i]
        v = doc["bufferViews"][a["bufferView"]]
        dt, _ = comps[a["componentType"]]
        n = a["count"] * sizes[a["type"]]
        arr = np.frombuffer(bin_, dtype=dt, count=n, offset=v.get("byteOffset", 0) + a.get("byteOffset", 0))
        return arr.reshape(a["count"], sizes[a["type"]]) if sizes[a["type"]] > 1 else arr

    out = []
    for mesh in doc.get("meshes", []):
        for prim in mesh["primitives"]:
            name = doc["materials"][prim["material"]]["name"] if "material" in prim else mesh.get("name", "mesh")
            nrm = acc(prim["attributes"]["NORMAL"]) if "NORMAL" in prim["attributes"] else None
            out.append((name, acc(prim["attributes"]["POSITION"]), nrm, acc(prim["indices"]).astype(np.uint32)))
    return out


def gltf_translation(t: np.ndarray) -> np.ndarray:
    """Patch axes → glTF axes (z flips)."""
    t = np.asarray(t, np.float32).reshape(-1, 3).copy()
    t[:, 2] *= -1
    return t


def gltf_rotation(q: np.ndarray) -> np.ndarray:
    """A rotation (x, y, z, w) in patch axes → glTF axes: conjugation by the z mirror negates
    the x and y parts."""
    q = np.asarray(q, np.float32).reshape(-1, 4).copy()
    q[:, 0] *= -1
    q[:, 1] *= -1
    return q


class Timeline:
    """Playback times of a run (see the module doc)."""

    def __init__(self, snapshot_steps: list[int], seconds_per_step: float):
        self.steps = sorted(snapshot_steps)
        self.sps = float(seconds_per_step)
        self.lead_in_s = (self.steps[1] - self.steps[0]) * self.sps if len(self.steps) > 1 else 0.0

    def at(self, step: float) -> float:
        return self.lead_in_s + step * self.sps

    def frame_span(self, i: int) -> tuple[float, float | None]:
        """When wall frame ``i`` is shown: [start, end) (end None: to the end)."""
        end = None if i + 1 == len(self.steps) else self.at(self.steps[i])
        start = 0.0 if i == 0 else self.at(self.steps[i - 1])
        if i == 0:
            end = self.lead_in_s if len(self.steps) > 1 else None
        return start, end

    def piece_shown_from(self, fall_step: int) -> float:
        """When a piece that fell in (0-based) step ``fall_step`` appears in its socket: the start
        of the interval of the first snapshot that lacks it."""
        done = fall_step + 1
        for i, s in enumerate(self.steps):
            if s >= done:
                return self.frame_span(i)[0]
        return self.at(self.steps[-1])


class _Glb:
    """A minimal glTF 2.0 binary writer."""

    def __init__(self):
        self.bin = bytearray()
        self.doc = {"asset": {"version": "2.0", "generator": "deepweather animation",
                              "extras": {"axes": "Y-up, metres, exterior face at z = 0 facing +Z"}},
                    "scene": 0, "scenes": [{"nodes": []}], "nodes": [], "meshes": [], "materials": [],
                    "accessors": [], "bufferViews": [], "animations": []}

    def view(self, data: bytes, target: int | None = None) -> int:
        while len(self.bin) % 4:
            self.bin.append(0)
        v = {"buffer": 0, "byteOffset": len(self.bin), "byteLength": len(data)}
        if target:
            v["target"] = target
        self.bin += data
        self.doc["bufferViews"].append(v)
        return len(self.doc["bufferViews"]) - 1

    def accessor(self, arr: np.ndarray, kind: str, target: int | None = None, minmax: bool = False) -> int:
        arr = np.ascontiguousarray(arr)
        comp = {np.dtype(np.float32): 5126, np.dtype(np.uint32): 5125}[arr.dtype]
        a = {"bufferView": self.view(arr.tobytes(), target), "componentType": comp, "count": int(arr.shape[0]), "type": kind}
        if minmax:
            a["min"] = np.atleast_1d(arr.min(0)).astype(float).tolist()
            a["max"] = np.atleast_1d(arr.max(0)).astype(float).tolist()
        self.doc["accessors"].append(a)
        return len(self.doc["accessors"]) - 1

    def material(self, name: str, looks: dict) -> int:
        names = [m["name"] for m in self.doc["materials"]]
        if name in names:
            return names.index(name)
        rgb, metal, rough = looks.get(name, ([0.7, 0.7, 0.7], 0.0, 0.8))
        self.doc["materials"].append({"name": name, "pbrMetallicRoughness": {
            "baseColorFactor": [*map(float, rgb), 1.0], "metallicFactor": float(metal), "roughnessFactor": float(rough)}})
        return len(self.doc["materials"]) - 1

    def mesh(self, name: str, prims, looks: dict) -> int:
        out = []
        for mat, pos, nrm, idx in prims:
            attrs = {"POSITION": self.accessor(np.asarray(pos, np.float32), "VEC3", 34962, minmax=True)}
            if nrm is not None:
                attrs["NORMAL"] = self.accessor(np.asarray(nrm, np.float32), "VEC3", 34962)
            out.append({"attributes": attrs, "indices": self.accessor(np.asarray(idx, np.uint32), "SCALAR", 34963),
                        "material": self.material(mat, looks)})
        self.doc["meshes"].append({"name": name, "primitives": out})
        return len(self.doc["meshes"]) - 1

    def node(self, **kw) -> int:
        self.doc["nodes"].append(kw)
        return len(self.doc["nodes"]) - 1

    def write(self, path: Path) -> None:
        while len(self.bin) % 4:
            self.bin.append(0)
        self.doc["buffers"] = [{"byteLength": len(self.bin)}]
        js = json.dumps(self.doc, separators=(",", ":")).encode()
        js += b" " * (-len(js) % 4)
        total = 12 + 8 + len(js) + 8 + len(self.bin)
        with open(path, "wb") as f:
            f.write(struct.pack("<III", MAGIC, 2, total))
            f.write(struct.pack("<II", len(js), 0x4E4F534A))
            f.write(js)
            f.write(struct.pack("<II", len(self.bin), 0x004E4942))
            f.write(self.bin)


def _step_keys(on: float, off: float | None) -> tuple[np.ndarray, np.ndarray]:
    """STEP scale keys: hidden before ``on``, shown from ``on`` until ``off``."""
    times, vals = [], []
    if on > 0:
        times.append(0.0)
        vals.append(0.0)
    times.append(on)
    vals.append(1.0)
    if off is not None and off > on:
        times.append(off)
        vals.append(0.0)
    t = np.array(times, np.float32)
    v = np.repeat(np.array(vals, np.float32)[:, None], 3, axis=1)
    return t, v


def seconds_per_step(scene) -> float:
    """``falls.seconds_per_step`` of a scene."""
    import tomllib

    return float(tomllib.loads(scene.to_toml())["falls"]["seconds_per_step"])


def animate_falls(scene) -> bool:
    import tomllib

    return bool(tomllib.loads(scene.to_toml())["simulation"].get("animate_falls", False))


def posed_positions(sim) -> np.ndarray:
    """Voxel positions with every fallen piece where its fall animation has it now (the last
    key of its track); other voxels as they are. Patch axes, m."""
    pos = np.array(sim.positions, np.float64)
    tracks = sim.fall_tracks()
    if not tracks:
        return pos
    fallen = sim._core.fallen_pieces()
    for t in tracks:
        ids = np.asarray(fallen[t["piece"]]["voxels"], np.int64)
        x, y, z, w = (float(c) for c in t["rotations"][-1])
        r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                      [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                      [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
        com = np.asarray(t["com"], np.float64)
        pos[ids] = (pos[ids] - com) @ r.T + np.asarray(t["translations"][-1], np.float64)
    return pos


def collect(sim, frames: list[tuple[int, Path]]) -> dict:
    """Everything the exporters need: the timeline, the wall frames (step, primitives) and the
    pieces (track, fall step, mesh around its centre of mass)."""
    tracks = sim.fall_tracks(finish=True)
    fallen = sim._core.fallen_pieces()
    tl = Timeline([s for s, _ in frames], seconds_per_step(sim.scene))
    pieces = []
    for t in tracks:
        p = fallen[t["piece"]]
        pieces.append({"track": t, "step": int(p["step"]), "time_s": float(p["time_s"]),
                       "mesh": sim._core.piece_mesh(int(t["piece"]), list(map(float, t["com"])))})
    return {"timeline": tl, "frames": [(s, read_glb(p)) for s, p in frames], "pieces": pieces}


def piece_times(data: dict) -> list[dict]:
    """Per piece: its fall (simulated time and step) and when things happen on the animation
    timeline (what summary.json records)."""
    tl = data["timeline"]
    out = []
    for p in data["pieces"]:
        t = p["track"]
        off = tl.lead_in_s
        rel = lambda x: None if x is None else off + float(x)  # noqa: E731
        out.append({"piece": int(t["piece"]), "step": p["step"], "time_s": p["time_s"],
                    "animation_s": off + float(t["start_s"]), "shown_from_s": tl.piece_shown_from(p["step"]),
                    "release_s": rel(t["release_s"]), "landed_s": rel(t["landed_s"]), "rest_s": rel(t["rest_s"]),
                    "release_height_m": float(t["release_height_m"]), "mass_kg": float(t["mass_kg"]),
                    "rest_position_m": [float(x) for x in t["translations"][-1]]})
    return out


def write_gltf(data: dict, path: str | Path) -> Path:
    """``animation.glb``: wall frames and falling pieces in one animation (module doc)."""
    path = Path(path)
    looks = {n: (rgb, m, r) for n, rgb, m, r in _core.material_looks()}
    tl = data["timeline"]
    g = _Glb()
    root_children = []
    channels, samplers = [], []

    def animate(node: int, path_: str, times: np.ndarray, values: np.ndarray, interp: str):
        inp = g.accessor(np.asarray(times, np.float32), "SCALAR", minmax=True)
        kind = {"translation": "VEC3", "scale": "VEC3", "rotation": "VEC4"}[path_]
        out = g.accessor(np.asarray(values, np.float32), kind)
        samplers.append({"input": inp, "output": out, "interpolation": interp})
        channels.append({"sampler": len(samplers) - 1, "target": {"node": node, "path": path_}})

    wall_nodes = []
    for i, (step, prims) in enumerate(data["frames"]):
        mesh = g.mesh(f"wall_{step:06d}", prims, looks)
        n = g.node(name=f"wall_{step:06d}", mesh=mesh, extras={"step": step})
        on, off = tl.frame_span(i)
        animate(n, "scale", *_step_keys(on, off), "STEP")
        wall_nodes.append(n)
    wall = g.node(name="wall", children=wall_nodes)
    root_children.append(wall)
    piece_nodes = []
    for p, times in zip(data["pieces"], piece_times(data)):
        t = p["track"]
        if not p["mesh"]:
            continue  # a piece of cavity air: nothing to show
        com = gltf_translation(t["com"])[0]
        mesh = g.mesh(f"piece_{t['piece']:04d}", [(m, pos, nrm, idx) for m, pos, nrm, idx in p["mesh"]], looks)
        n = g.node(name=f"piece_{t['piece']:04d}", mesh=mesh, translation=com.astype(float).tolist(),
                   extras={"step": p["step"], "time_s": p["time_s"], "animation_s": times["animation_s"]})
        keys = np.asarray(t["times"], np.float64) + tl.lead_in_s
        animate(n, "translation", keys, gltf_translation(t["translations"]), "LINEAR")
        animate(n, "rotation", keys, gltf_rotation(t["rotations"]), "LINEAR")
        animate(n, "scale", *_step_keys(times["shown_from_s"], None), "STEP")
        piece_nodes.append(n)
    root_children.append(g.node(name="pieces", children=piece_nodes))
    root = g.node(name="deepweather", children=root_children)
    g.doc["scenes"][0]["nodes"] = [root]
    g.doc["animations"].append({"name": "run", "channels": channels, "samplers": samplers})
    g.write(path)
    return path


def have_usd() -> bool:
    try:
        import pxr  # noqa: F401
    except ImportError:
        return False
    return True


def write_usd(data: dict, path: str | Path, fps: float = 24.0) -> Path:
    """``animation.usdc``: the same prims with USD time samples (module doc)."""
    from pxr import Gf, Tf, Usd, UsdGeom, Vt

    path = Path(path)
    looks = {n: (rgb, m, r) for n, rgb, m, r in _core.material_looks()}
    tl = data["timeline"]
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetTimeCodesPerSecond(fps)
    stage.SetFramesPerSecond(fps)
    root = UsdGeom.Xform.Define(stage, "/deepweather")
    stage.SetDefaultPrim(root.GetPrim())
    end = tl.at(data["frames"][-1][0]) if data["frames"] else 0.0
    for p in data["pieces"]:
        if len(p["track"]["times"]):
            end = max(end, tl.lead_in_s + float(p["track"]["times"][-1]))

    def mesh(parent: str, prims):
        for k, (mat, pos, nrm, idx) in enumerate(prims):
            m = UsdGeom.Mesh.Define(stage, f"{parent}/{Tf.MakeValidIdentifier(mat)}_{k}")
            m.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(pos, np.float32)))
            m.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(idx) // 3, 3, np.int32)))
            m.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.ascontiguousarray(idx, np.int32)))
            m.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
            if nrm is not None:
                m.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(nrm, np.float32)))
                m.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
            rgb = looks.get(mat, ([0.7, 0.7, 0.7], 0, 0))[0]
            m.CreateDisplayColorAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, rgb))]))

    def visibility(prim, on: float, off: float | None, scale: bool = True):
        """``visibility`` time samples, and (for importers that ignore animated visibility, such as
        Blender's) a scale that jumps between 0 and 1 at the same times."""
        vis = UsdGeom.Imageable(prim).CreateVisibilityAttr()
        eps = 1e-3
        keys = []
        if on > 0:
            vis.Set(UsdGeom.Tokens.invisible, 0.0)
            keys += [(0.0, 0.0), (on * fps - eps, 0.0)]
        vis.Set(UsdGeom.Tokens.inherited, on * fps)
        keys.append((on * fps, 1.0))
        if off is not None and off > on:
            vis.Set(UsdGeom.Tokens.invisible, off * fps)
            keys += [(off * fps - eps, 1.0), (off * fps, 0.0)]
        if scale:
            op = UsdGeom.Xformable(prim).AddScaleOp()
            for tc, v in keys:
                op.Set(Gf.Vec3f(v, v, v), tc)

    UsdGeom.Xform.Define(stage, "/deepweather/wall")
    for i, (step, prims) in enumerate(data["frames"]):
        xf = UsdGeom.Xform.Define(stage, f"/deepweather/wall/frame_{step:06d}")
        mesh(str(xf.GetPath()), prims)
        visibility(xf.GetPrim(), *tl.frame_span(i))
    UsdGeom.Xform.Define(stage, "/deepweather/pieces")
    for p, times in zip(data["pieces"], piece_times(data)):
        t = p["track"]
        if not p["mesh"]:
            continue
        xf = UsdGeom.Xform.Define(stage, f"/deepweather/pieces/piece_{t['piece']:04d}")
        mesh(str(xf.GetPath()), p["mesh"])
        top, oop = xf.AddTranslateOp(), xf.AddOrientOp()
        tr, rot = gltf_translation(t["translations"]), gltf_rotation(t["rotations"])
        for k, tk in enumerate(np.asarray(t["times"], np.float64) + tl.lead_in_s):
            top.Set(Gf.Vec3d(*map(float, tr[k])), tk * fps)
            x, y, z, w = map(float, rot[k])
            oop.Set(Gf.Quatf(w, x, y, z), tk * fps)
        visibility(xf.GetPrim(), times["shown_from_s"], None)
    stage.SetStartTimeCode(0.0)
    stage.SetEndTimeCode(end * fps)
    stage.GetRootLayer().Save()
    return path
