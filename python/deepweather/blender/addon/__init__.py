"""Deep weathering for Blender (a Blender 4.2+ extension).

In the 3D view's sidebar (N), tab "Weathering": select faces of a wall mesh in Edit Mode,
choose a preset and the main parameters, press "Weather selected area". The simulation runs in
the background with progress in the panel and the status bar (Esc or "Cancel" stops it); the
snapshots come in as a collection, an object per material, with visibility keyed so that the
timeline plays the weathering, and the selected faces are cut out of the wall so the weathered
patch replaces them (Verhulst et al. 2023, Fig. 1).
"""

from __future__ import annotations

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, PointerProperty, StringProperty

from . import weather

_RUNNERS: dict[str, weather.Runner] = {}


_PRESET_ITEMS: list = []  # Blender needs the strings of dynamic enum items kept alive


def _presets(self, context):
    if not _PRESET_ITEMS:
        from deepweather import _core

        _PRESET_ITEMS.extend((name, name, desc) for name, desc in _core.presets())
    return _PRESET_ITEMS


class DeepweatherSettings(bpy.types.PropertyGroup):
    preset: EnumProperty(name="Preset", items=_presets, description="The wall build-up and climate to start from")
    steps: IntProperty(name="Steps", default=60, min=1, max=1_000_000, description="Simulation steps")
    snapshot_every: IntProperty(name="Snapshot every", default=10, min=1, description="Steps between snapshots")
    seed: IntProperty(name="Seed", default=1, min=0)
    voxel_size_mm: FloatProperty(name="Voxel size (mm)", default=0.0, min=0.0, soft_max=20.0, description="0 = the preset's")
    fit_to_selection: BoolProperty(name="Fit patch to selection", default=True, description="Patch width and height from the selected faces (else the preset's, centred)")
    frames_per_snapshot: IntProperty(name="Frames per snapshot", default=10, min=1)
    cut_patch: BoolProperty(name="Cut patch out of wall", default=True)
    progress: FloatProperty(name="Progress", default=0.0, min=0.0, max=1.0, subtype="FACTOR")
    status: StringProperty(name="Status", default="")
    running: BoolProperty(default=False)


def _patch_size(scene) -> list[float]:
    import tomllib

    return [float(x) for x in tomllib.loads(scene.to_toml())["patch"]["size"]]


def build_scene(settings, frame: weather.PatchFrame | None):
    """The deepweather Scene for ``settings``: the preset, with the seed and voxel size
    asked for and, if ``fit_to_selection``, the selection's width and height (the preset's
    depth is kept)."""
    from deepweather.scene import Scene

    overrides = {"simulation.seed": int(settings.seed)}
    if settings.voxel_size_mm > 0:
        overrides["patch.h"] = settings.voxel_size_mm / 1000.0
    if settings.fit_to_selection and frame is not None:
        depth = _patch_size(Scene.load(settings.preset))[2]
        overrides["patch.size"] = [round(frame.width, 6), round(frame.height, 6), depth]
    return Scene.load(settings.preset, overrides)


def _centred(frame: weather.PatchFrame, scene) -> weather.PatchFrame:
    """``frame`` moved so that a patch of ``scene``'s size is centred on the selection."""
    from mathutils import Vector

    w, h, _ = _patch_size(scene)
    u, v = Vector(frame.across), Vector(frame.up)
    c = Vector(frame.origin) + u * frame.width / 2 + v * frame.height / 2
    o = c - u * w / 2 - v * h / 2
    return weather.PatchFrame(tuple(o), frame.across, frame.up, frame.normal, w, h, frame.faces)


class DEEPWEATHER_OT_weather_selected(bpy.types.Operator):
    """Simulate deep weathering on the selected faces and import the snapshots"""

    bl_idname = "deepweather.weather_selected"
    bl_label = "Weather selected area"
    bl_options = {"REGISTER", "UNDO"}

    _timer = None
    _key = ""

    @classmethod
    def poll(cls, context):
        o = context.active_object
        return o is not None and o.type == "MESH" and not context.scene.deepweather.running

    def _prepare(self, context):
        s = context.scene.deepweather
        obj = context.active_object
        frame = weather.selection_frame(obj)
        scene = build_scene(s, frame)
        if not s.fit_to_selection:
            frame = _centred(frame, scene)
        return obj, frame, scene

    def _finish(self, context, obj, frame, runner: weather.Runner):
        s = context.scene.deepweather
        if obj.mode == "EDIT":
            bpy.ops.object.mode_set(mode="OBJECT")
        name = f"Weathered {obj.name}"
        root, _ = weather.import_snapshots(context, frame, runner.snapshots, name, s.frames_per_snapshot)
        if s.cut_patch:
            weather.cut_patch(obj, frame.faces)
        s.status = f"{runner.status}; imported into “{root.name}”"
        s.progress = 1.0
        return root

    def execute(self, context):
        """Runs in the foreground (scripts, tests, Redo)."""
        s = context.scene.deepweather
        try:
            obj, frame, scene = self._prepare(context)
        except Exception as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        runner = weather.Runner(scene, s.steps, s.snapshot_every, seed=s.seed)
        runner.run()
        if runner.error:
            self.report({"ERROR"}, runner.error)
            return {"CANCELLED"}
        self._finish(context, obj, frame, runner)
        self.report({"INFO"}, s.status)
        return {"FINISHED"}

    def invoke(self, context, event):
        """Runs in the background with progress; Esc cancels."""
        s = context.scene.deepweather
        try:
            obj, frame, scene = self._prepare(context)
        except Exception as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        self._obj_name, self._frame = obj.name, frame
        self._key = f"{obj.name}:{id(self)}"
        _RUNNERS[self._key] = weather.Runner(scene, s.steps, s.snapshot_every, seed=s.seed).start()
        s.running, s.progress, s.status = True, 0.0, "generating the wall"
        wm = context.window_manager
        wm.progress_begin(0, 1000)
        self._timer = wm.event_timer_add(0.25, window=context.window)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        s = context.scene.deepweather
        runner = _RUNNERS.get(self._key)
        if runner is None:
            return self._end(context, {"CANCELLED"})
        if event.type == "ESC" or (not s.running and not runner.done):
            runner.cancel()
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        s.progress, s.status = runner.progress, runner.status
        context.window_manager.progress_update(int(runner.progress * 1000))
        for area in context.screen.areas if context.screen else []:
            if area.type == "VIEW_3D":
                area.tag_redraw()
        if not runner.done:
            return {"PASS_THROUGH"}
        if runner.error:
            self.report({"ERROR"}, runner.error)
            return self._end(context, {"CANCELLED"})
        if runner.cancelled:
            s.status = runner.status
            self.report({"WARNING"}, f"weathering {runner.status}")
            return self._end(context, {"CANCELLED"})
        obj = bpy.data.objects.get(self._obj_name)
        self._finish(context, obj, self._frame, runner)
        self.report({"INFO"}, s.status)
        return self._end(context, {"FINISHED"})

    def _end(self, context, result):
        wm = context.window_manager
        if self._timer:
            wm.event_timer_remove(self._timer)
        wm.progress_end()
        _RUNNERS.pop(self._key, None)
        context.scene.deepweather.running = False
        return result


class DEEPWEATHER_OT_cancel(bpy.types.Operator):
    """Stop the weathering run in progress"""

    bl_idname = "deepweather.cancel"
    bl_label = "Cancel"

    def execute(self, context):
        for r in _RUNNERS.values():
            r.cancel()
        context.scene.deepweather.running = False
        return {"FINISHED"}


class DEEPWEATHER_PT_panel(bpy.types.Panel):
    bl_label = "Deep Weathering"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Weathering"

    def draw(self, context):
        s = context.scene.deepweather
        col = self.layout.column()
        col.prop(s, "preset")
        col.prop(s, "steps")
        col.prop(s, "snapshot_every")
        col.prop(s, "seed")
        col.prop(s, "voxel_size_mm")
        col.prop(s, "fit_to_selection")
        col.prop(s, "frames_per_snapshot")
        col.prop(s, "cut_patch")
        if s.running:
            if hasattr(col, "progress"):
                col.progress(factor=s.progress, text=s.status)
            else:
                col.label(text=f"{s.progress:.0%} {s.status}")
            col.operator("deepweather.cancel", icon="CANCEL")
        else:
            col.operator("deepweather.weather_selected", icon="MOD_OCEAN")
            if s.status:
                col.label(text=s.status)


CLASSES = (DeepweatherSettings, DEEPWEATHER_OT_weather_selected, DEEPWEATHER_OT_cancel, DEEPWEATHER_PT_panel)


def register():
    for c in CLASSES:
        bpy.utils.register_class(c)
    bpy.types.Scene.deepweather = PointerProperty(type=DeepweatherSettings)


def unregister():
    for r in _RUNNERS.values():
        r.cancel()
    del bpy.types.Scene.deepweather
    for c in reversed(CLASSES):
        bpy.utils.unregister_class(c)
