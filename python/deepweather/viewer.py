"""A browser viewer of a run folder (the ``view`` command): viser on 127.0.0.1, a time slider
over the snapshots, a visibility toggle per material, and cracks and fallen pieces where the
run wrote them (``frames/NNNNNN.cracks.ply``, ``frames/NNNNNN.fallen.glb``).

The meshes of one snapshot are sent to the browser when the slider reaches it (a large run's
snapshots do not all fit in a browser at once); the files are read once and kept.
"""

from __future__ import annotations

import re
import threading
import time
from pathlib import Path

import numpy as np

INSTALL_HINT = "the viewer needs viser: pip install 'deepweather[viewer]'"


def have_viser() -> bool:
    try:
        import viser  # noqa: F401
    except ImportError:
        return False
    return True


def snapshot_steps(run_dir: Path) -> list[int]:
    steps = sorted(int(p.name[:6]) for p in (run_dir / "frames").glob("*.glb") if re.fullmatch(r"\d{6}\.glb", p.name))
    if not steps:
        raise FileNotFoundError(f"{run_dir}: no frames/NNNNNN.glb (not a run folder?)")
    return steps


def load_meshes(glb: Path) -> dict[str, tuple[np.ndarray, np.ndarray, tuple[float, float, float]]]:
    """material → (vertices, faces, sRGB colour) of a GLB written by deepweather."""
    import trimesh

    scene = trimesh.load(glb, force="scene")
    out = {}
    for name, geom in scene.geometry.items():
        transform = scene.graph.get(name)[0] if name in scene.graph.nodes else np.eye(4)
        g = geom.copy()
        g.apply_transform(transform)
        mat = getattr(g.visual, "material", None)
        key = getattr(mat, "name", None) or name
        c = getattr(mat, "baseColorFactor", None)
        c = np.array(c if c is not None else [180, 180, 180, 255], float)[:3]
        c = c / 255.0 if c.max() > 1.0 else c
        srgb = np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055)
        out[key] = (np.asarray(g.vertices, np.float32), np.asarray(g.faces, np.uint32), tuple(float(x) for x in srgb))
    return out


def _wxyz_towards(d):
    """Quaternion (w, x, y, z) turning −Z (a light's direction in three.js terms, from its
    position to its target) so the light shines along −``d`` (``d`` points at the light)."""
    d = np.asarray(d, float) / np.linalg.norm(d)
    a = np.array([0.0, 0.0, 1.0])  # +Z maps to d: the light sits at +d and shines back
    v = np.cross(a, d)
    c = float(a @ d)
    if np.linalg.norm(v) < 1e-9:
        return (1.0, 0.0, 0.0, 0.0) if c > 0 else (0.0, 1.0, 0.0, 0.0)
    q = np.array([1.0 + c, *v])
    q /= np.linalg.norm(q)
    return tuple(float(x) for x in q)


class Viewer:
    """The viewer of ``run_dir`` served on 127.0.0.1:``port`` (0 = a free port)."""

    def __init__(self, run_dir: str | Path, port: int = 8080, prefer_smooth: bool = True):
        import viser

        self.run_dir = Path(run_dir)
        self.steps = snapshot_steps(self.run_dir)
        self.prefer_smooth = prefer_smooth
        self._cache: dict[int, dict] = {}
        self._handles: list = []
        self._lock = threading.Lock()
        self.server = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
        self.port = self.server.get_port()
        self.server.scene.set_up_direction("+y")
        self.server.gui.configure_theme(show_logo=False)
        # A dim environment and a low sun from the upper left, so that light plaster reads
        # against the white background and relief shows.
        self.server.scene.configure_environment_map("city", environment_intensity=0.35)
        self.server.scene.configure_default_lights(enabled=False)
        sun = np.array([-0.55, 0.55, 0.63])
        self.server.scene.add_light_directional("/sun", intensity=2.2, wxyz=_wxyz_towards(sun))
        first = self.meshes(self.steps[-1])
        self.materials = sorted({m for s in [first] for m in s})
        lo, hi = self._bounds(first)
        centre, extent = (lo + hi) / 2, float(np.max(hi - lo))
        self._camera = (tuple(centre + np.array([0.45, 0.3, 1.5]) * extent), tuple(centre))
        self.server.initial_camera.position = self._camera[0]
        self.server.initial_camera.look_at = self._camera[1]
        self.server.initial_camera.up = (0.0, 1.0, 0.0)
        self.label = self.server.gui.add_markdown(self._label(self.steps[-1]))
        self.slider = self.server.gui.add_slider("snapshot", min=0, max=max(len(self.steps) - 1, 1), step=1, initial_value=len(self.steps) - 1, disabled=len(self.steps) < 2)
        self.toggles = {}
        with self.server.gui.add_folder("materials"):
            for m in self.materials:
                cb = self.server.gui.add_checkbox(m.replace("_", " "), initial_value=True)
                cb.on_update(lambda _e: self.show(self.current))
                self.toggles[m] = cb
        self.slider.on_update(lambda _e: self.show(self.steps[min(int(self.slider.value), len(self.steps) - 1)]))
        self.current = self.steps[-1]
        self.show(self.current)

    def _label(self, step: int) -> str:
        return f"**{self.run_dir.name}** — step {step} ({self.steps.index(step) + 1} of {len(self.steps)} snapshots)"

    @staticmethod
    def _bounds(meshes):
        vs = [v for v, _, _ in meshes.values() if len(v)]
        if not vs:
            return np.zeros(3), np.ones(3)
        allv = np.concatenate(vs)
        return allv.min(0), allv.max(0)

    def meshes(self, step: int) -> dict:
        if step not in self._cache:
            base = self.run_dir / "frames" / f"{step:06d}"
            smooth = base.with_suffix(".smooth.glb")
            glb = smooth if self.prefer_smooth and smooth.exists() else base.with_suffix(".glb")
            self._cache[step] = load_meshes(glb)
            fallen = base.with_suffix(".fallen.glb")
            if fallen.exists():
                self._cache[step].update({f"fallen {k}": v for k, v in load_meshes(fallen).items()})
        return self._cache[step]

    def show(self, step: int) -> None:
        """Shows snapshot ``step`` with the materials ticked."""
        with self._lock:
            self.current = step
            for h in self._handles:
                h.remove()
            self._handles = []
            for name, (v, f, colour) in self.meshes(step).items():
                base = name.removeprefix("fallen ")
                if base in self.toggles and not self.toggles[base].value:
                    continue
                self._handles.append(
                    self.server.scene.add_mesh_simple(f"/wall/{name.replace(' ', '_')}", vertices=v, faces=f, color=colour, flat_shading=False, side="double")
                )
            cracks = self.run_dir / "frames" / f"{step:06d}.cracks.ply"
            if cracks.exists():
                pts, _, edges = read_cracks_ply(cracks)
                if len(edges):
                    # Patch axes → the viewer's glTF axes (z flipped).
                    p = pts * np.array([1.0, 1.0, -1.0], np.float32)
                    segs = np.stack([p[edges[:, 0]], p[edges[:, 1]]], axis=1)
                    self._handles.append(self.server.scene.add_line_segments("/cracks", points=segs, colors=(0, 200, 220), thickness=0.0015))
            self.label.content = self._label(step)

    def serve_forever(self) -> None:
        try:
            while True:
                time.sleep(1.0)
        finally:
            self.server.stop()

    def stop(self) -> None:
        self.server.stop()


def read_cracks_ply(path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Reads a ``NNNNNN.cracks.ply`` (ASCII: vertices x y z crack, edges vertex1 vertex2):
    points (N, 3) in patch axes, crack id per point (N,), edges (E, 2)."""
    lines = open(path).read().splitlines()
    nv = ne = 0
    i = 0
    while i < len(lines) and lines[i] != "end_header":
        parts = lines[i].split()
        if parts[:2] == ["element", "vertex"]:
            nv = int(parts[2])
        elif parts[:2] == ["element", "edge"]:
            ne = int(parts[2])
        i += 1
    body = lines[i + 1 :]
    v = np.array([r.split() for r in body[:nv]], float).reshape(nv, 4)
    e = np.array([r.split() for r in body[nv : nv + ne]], int).reshape(ne, 2)
    return v[:, :3].astype(np.float32), v[:, 3].astype(np.int64), e
