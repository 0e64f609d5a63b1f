"""What the "Weather selected area" operator does, apart from its user interface.

1. ``selection_frame``: the selected faces of a mesh → a patch frame (origin, across, up,
   outward normal) and the selection's width and height.
2. ``Runner``: the simulation in a background thread (the core releases the GIL while it
   steps), writing a voxel GLB per snapshot into a temporary folder; it reports progress and
   can be cancelled between steps.
3. ``import_snapshots``: the snapshots as a collection, one child collection per snapshot and an
   object per material, placed on the selection, visibility keyed so that the timeline plays the
   weathering.
4. ``cut_patch``: removes the selected faces from the wall so the patch replaces them.

Axes: deepweather's GLB is Y-up with the exterior at z = 0 facing +Z; Blender's importer turns
that into Z-up with the exterior facing −Y, x across and y into the wall. The patch object's
matrix maps those local axes onto (across, −normal, up) of the selection.
"""

from __future__ import annotations

import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path


@dataclass
class PatchFrame:
    origin: tuple  # world position of the patch's (x, y) = (0, 0) corner on the wall face
    across: tuple
    up: tuple
    normal: tuple  # outward
    width: float
    height: float
    faces: list = field(default_factory=list)  # indices of the selected faces

    def matrix(self):
        from mathutils import Matrix, Vector

        u, v, n = Vector(self.across), Vector(self.up), Vector(self.normal)
        m = Matrix((u, -n, v)).transposed().to_4x4()
        m.translation = Vector(self.origin)
        return m


def selection_frame(obj) -> PatchFrame:
    """The patch frame of ``obj``'s selected faces (world space)."""
    import bmesh
    from mathutils import Vector

    me = obj.data
    if obj.mode == "EDIT":
        bm = bmesh.from_edit_mesh(me)
    else:
        bm = bmesh.new()
        bm.from_mesh(me)
    bm.faces.ensure_lookup_table()
    sel = [f for f in bm.faces if f.select]
    if not sel:
        raise ValueError("select the faces of the wall to weather (Edit Mode, face select)")
    mw = obj.matrix_world
    nm = mw.to_3x3().inverted_safe().transposed()
    n = Vector((0, 0, 0))
    for f in sel:
        n += (nm @ f.normal) * f.calc_area()
    if n.length < 1e-12:
        raise ValueError("the selected faces have no common outward direction")
    n.normalize()
    world_up = Vector((0, 0, 1)) if abs(n.z) < 0.95 else Vector((0, 1, 0))
    v = (world_up - n * world_up.dot(n)).normalized()
    u = v.cross(n).normalized()
    pts = [mw @ vert.co for f in sel for vert in f.verts]
    us = [p.dot(u) for p in pts]
    vs = [p.dot(v) for p in pts]
    ns = [p.dot(n) for p in pts]
    umin, vmin, nmax = min(us), min(vs), max(ns)
    origin = u * umin + v * vmin + n * nmax
    faces = [f.index for f in sel]
    if obj.mode != "EDIT":
        bm.free()
    return PatchFrame(tuple(origin), tuple(u), tuple(v), tuple(n), max(us) - umin, max(vs) - vmin, faces)


@dataclass
class Snapshot:
    step: int
    time_s: float
    glb: Path


class Runner:
    """Runs ``scene`` for ``steps`` in a thread, a snapshot every ``snapshot_every`` steps."""

    def __init__(self, scene, steps: int, snapshot_every: int, seed: int | None = None, out: Path | None = None):
        self.scene = scene
        self.steps = int(steps)
        self.every = max(1, int(snapshot_every))
        self.seed = seed
        self.out = Path(out) if out else Path(tempfile.mkdtemp(prefix="deepweather-"))
        self.snapshots: list[Snapshot] = []
        self.progress = 0.0
        self.status = "generating the wall"
        self.error: str | None = None
        self.cancelled = False
        self.done = False
        self._cancel = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> "Runner":
        self._thread = threading.Thread(target=self.run, name="deepweather", daemon=True)
        self._thread.start()
        return self

    def cancel(self) -> None:
        self._cancel.set()

    def join(self, timeout: float | None = None) -> None:
        if self._thread:
            self._thread.join(timeout)

    def _snapshot(self, sim) -> None:
        p = self.out / f"{sim.step_index:06d}.glb"
        sim.export_glb(p)
        self.snapshots.append(Snapshot(sim.step_index, sim.time, p))

    def run(self) -> None:
        """The whole run, in the calling thread."""
        try:
            from deepweather.simulation import Simulation

            sim = Simulation(self.scene, seed=self.seed)
            self._snapshot(sim)
            t0 = time.perf_counter()
            for i in range(self.steps):
                if self._cancel.is_set():
                    self.cancelled = True
                    self.status = f"cancelled at step {i}"
                    return
                sim.step(1)
                if sim.step_index % self.every == 0 or i + 1 == self.steps:
                    self._snapshot(sim)
                self.progress = (i + 1) / max(self.steps, 1)
                rate = (i + 1) / max(time.perf_counter() - t0, 1e-9)
                self.status = f"step {i + 1} of {self.steps} ({rate:.1f} steps/s)"
            self.progress = 1.0
            self.status = f"{self.steps} steps, {len(self.snapshots)} snapshots"
        except Exception as e:  # reported in Blender, never raised in the thread
            self.error = str(e.args[0]) if getattr(e, "args", None) else str(e)
        finally:
            self.done = True


def import_snapshots(context, frame: PatchFrame | None, snapshots: list[Snapshot], name: str, frames_per_snapshot: int = 10):
    """The snapshots as collection ``name`` (a child collection per snapshot, an object per
    material) under an empty placed on ``frame``; each snapshot is visible for
    ``frames_per_snapshot`` frames from frame 1 on. Returns (collection, empty)."""
    import bpy

    from deepweather import _core
    from deepweather.render import import_glb

    looks = {n: (rgb, metal, rough) for n, rgb, metal, rough in _core.material_looks()}
    scene = context.scene
    root = bpy.data.collections.new(name)
    scene.collection.children.link(root)
    empty = bpy.data.objects.new(f"{name} patch", None)
    empty.empty_display_type = "PLAIN_AXES"
    root.objects.link(empty)
    if frame is not None:
        empty.matrix_world = frame.matrix()
    k = max(1, int(frames_per_snapshot))
    n = len(snapshots)
    for i, snap in enumerate(snapshots):
        coll = bpy.data.collections.new(f"{name} step {snap.step:06d}")
        root.children.link(coll)
        objs = import_glb(bpy, snap.glb, looks, coll)
        first, last = 1 + i * k, 1 + (i + 1) * k
        for o in objs:
            o.parent = empty
            o["deepweather_step"] = snap.step
            o["deepweather_time_s"] = snap.time_s
            for f, hidden in ((1, i != 0), (first, False), (last, i != n - 1)):
                o.hide_viewport = o.hide_render = hidden
                o.keyframe_insert("hide_viewport", frame=f)
                o.keyframe_insert("hide_render", frame=f)
            if o.animation_data and o.animation_data.action:
                for fc in _fcurves(o.animation_data.action):
                    for kp in fc.keyframe_points:
                        kp.interpolation = "CONSTANT"
    scene.frame_start = 1
    scene.frame_end = max(1, n * k)
    return root, empty


def _fcurves(action):
    """F-curves of ``action`` (Blender 4.4+ layered actions keep them in channelbags)."""
    if hasattr(action, "fcurves") and len(action.fcurves):
        return list(action.fcurves)
    out = []
    for layer in getattr(action, "layers", []):
        for strip in layer.strips:
            for bag in getattr(strip, "channelbags", []):
                out += list(bag.fcurves)
    return out


def cut_patch(obj, faces: list[int]) -> None:
    """Deletes ``faces`` of ``obj``'s mesh (the area the weathered patch replaces)."""
    import bmesh

    me = obj.data
    editing = obj.mode == "EDIT"
    bm = bmesh.from_edit_mesh(me) if editing else bmesh.new()
    if not editing:
        bm.from_mesh(me)
    bm.faces.ensure_lookup_table()
    doomed = [bm.faces[i] for i in faces if i < len(bm.faces)]
    bmesh.ops.delete(bm, geom=doomed, context="FACES")
    if editing:
        bmesh.update_edit_mesh(me)
    else:
        bm.to_mesh(me)
        bm.free()
        me.update()
